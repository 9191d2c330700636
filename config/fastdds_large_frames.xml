<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS for processes that publish camera frames (docs/transport.md). The default
     shared-memory segment (512 KB) holds less than one 640x480 rgb8 frame (900 KB), so Fast
     DDS sends every frame in pieces and a best-effort reader (rviz, a sensor-data
     subscriber) loses the whole frame whenever one piece is overwritten before it is read.
     A 32 MB segment holds five 1920x1080 rgb8 frames (6.2 MB) whole.

     The segment belongs to the WRITER's process, and Fast DDS reserves all of it in /dev/shm
     when the participant starts (33 MB of memory a process). So only the package's frame
     publishers load it by default (sim_vehicle, `multicam-drive bag play`), unless
     FASTRTPS_DEFAULT_PROFILES_FILE or FASTDDS_DEFAULT_PROFILES_FILE is set. Export it for a
     camera driver started elsewhere to give its best-effort readers whole frames:
       export FASTRTPS_DEFAULT_PROFILES_FILE=$(multicam-drive transport --profile)
     Where /dev/shm is smaller than the segment (Docker's default is 64 MB), Fast DDS logs
     "Unable to Register SHM Transport" and that process uses UDP alone: it still works.
     UDPv4 stays for discovery and for other machines. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_large_frames</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
      <maxMessageSize>16777216</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp_large_frames</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="large_frames_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_large_frames</transport_id>
        <transport_id>udp_large_frames</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
