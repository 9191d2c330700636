<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS over UDP on loopback only: the package's nodes load it when
     ROS_AUTOMATIC_DISCOVERY_RANGE is LOCALHOST (drive_nodes/transport.py, docs/transport.md).
     With LOCALHOST, rmw_fastrtps replaces a profile's transports by shared memory + UDP, and a
     shared-memory participant that talked to a SIGKILLed process can stop delivering to its
     restarted successor (docs/faults.md). So those nodes run with
     ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT and this file, which is LOCALHOST's discovery
     without its shared memory: no multicast, unicast on 127.0.0.1, peers probed on
     127.0.0.1 (participant indices 0-31, as rmw does for LOCALHOST). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_loopback</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
      <maxInitialPeersRange>32</maxInitialPeersRange>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="udp_loopback_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator>
            <udpv4>
              <address>127.0.0.1</address>
            </udpv4>
          </locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator>
            <udpv4>
              <address>127.0.0.1</address>
            </udpv4>
          </locator>
        </initialPeersList>
      </builtin>
    </rtps>
  </participant>
</profiles>
