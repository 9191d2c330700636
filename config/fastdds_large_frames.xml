<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS for camera-sized messages between processes on one machine. The default
     shared-memory segment (512 KB) holds less than one 640x480 rgb8 frame (900 KB), so
     Fast DDS cuts every frame into pieces and a best-effort reader (rviz, a sensor-data
     subscriber) loses whole frames whenever one piece is overwritten before it is read.
     A 64 MB segment holds about ten 1920x1080 rgb8 frames (6.2 MB) whole.

     The segment belongs to the WRITER's process: this file helps what is published by the
     processes that load it (multicam_drive's nodes load it unless
     FASTRTPS_DEFAULT_PROFILES_FILE or FASTDDS_DEFAULT_PROFILES_FILE is set); export it for
     a camera driver started elsewhere to give its best-effort readers whole frames too:
       export FASTRTPS_DEFAULT_PROFILES_FILE=$(multicam-drive transport --profile)
     The segment is reserved lazily in /dev/shm (pages are used only as frames are written).
     UDPv4 stays for discovery and for other machines (docs/transport.md). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_large_frames</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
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
