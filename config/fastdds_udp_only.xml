<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS without its shared-memory transport (UDPv4 only): what the package's nodes that
     publish no camera frames load (drive_nodes/transport.py; docs/transport.md). A
     shared-memory writer that talked to a SIGKILLed reader can deliver little or nothing to
     the reader's restarted successor (docs/faults.md), so a restarted node would not drive
     again; over UDP it gets every message. rmw_fastrtps applies it with
     ROS_AUTOMATIC_DISCOVERY_RANGE SUBNET (the default); for LOCALHOST, where rmw adds shared
     memory back, the nodes load fastdds_udp_localhost.xml instead. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_only</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="udp_only_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>udp_only</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
