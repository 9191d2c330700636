# The simulated rig (multicam_drive.sim) as a rig file: a URDF-free description of the three
# cameras for perception and indicator_fusion (`-p rig_file:=<this file>`), and for a static
# tf publisher. Format: docs/rig.md. Copy it, measure your robot, and change the numbers.
#
# base_frame: the frame the extrinsics (and the scans' angles) refer to. Its z = 0 plane is
#   the ground the flat-ground model assumes (base_footprint if your base_link is above it).
# Per camera:
#   frame_id     the optical frame of its images and camera_info (z forward, x right, y down)
#   position_m   optical centre [x forward, y left, z up] in base_frame; z = mount height
#   yaw_deg      bearing of the optical axis, REP-103 (positive = left)
#   pitch_deg    downward pitch; omitted = the pitch that puts the flat-ground horizon on
#                the image's top-quarter line (12.81 deg here), as the simulator mounts them
#   hfov_deg     horizontal FOV of an ideal pinhole (centred principal point, square pixels)
#   or camera_matrix: {width: W, height: H, K: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
#                a calibration at W x H (scaled to the model input). A camera_info that
#                arrives on the camera's topic replaces either.
base_frame: base_link
cameras:
  left:
    frame_id: left_camera
    position_m: [0.0, 0.0, 0.5]
    yaw_deg: 60.0
    hfov_deg: 60.0
  center:
    frame_id: center_camera
    position_m: [0.0, 0.0, 0.5]
    yaw_deg: 0.0
    hfov_deg: 60.0
  right:
    frame_id: right_camera
    position_m: [0.0, 0.0, 0.5]
    yaw_deg: -60.0
    hfov_deg: 60.0
