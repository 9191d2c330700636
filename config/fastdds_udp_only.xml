<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS without its shared-memory transport (UDPv4 only), for robots that restart
     SIGKILLed nodes: a participant that was talking to a killed process over shared memory
     can stall for good (eProsima/Fast-DDS#5469; README "What happens when ...").
     export FASTRTPS_DEFAULT_PROFILES_FILE=$PWD/config/fastdds_udp_only.xml
     rmw_fastrtps applies it with ROS_AUTOMATIC_DISCOVERY_RANGE SUBNET (the default); with
     LOCALHOST it adds shared memory back. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_only</transport_id>
      <type>UDPv4</type>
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
