# Topic remaps of the robot graph (`multicam-drive up --remaps FILE`, or the launch file's
# remaps_file:=FILE): process -> {topic in the node: topic on the robot}. Processes:
# left/camera_ingest, center/camera_ingest, right/camera_ingest, perception,
# route_map_from_path, route_command, indicator_fusion, drive_controller. Not a ROS params
# file (rcl would refuse it); the parameters live in robot.yaml. An empty file means no
# remaps.
# route_command starts when this file names its route_map source, or a plan source for
# route_map_from_path, which then draws the route map from a nav2 global plan.

# usb_cam (one node per camera, namespaced):   /left_camera/image_raw
# v4l2_camera:                                   /left/image_raw (then no remap needed)
# camera_info_raw: the driver's calibration, published next to its images; camera_ingest
# republishes it matching the resized image for perception and fusion (docs/rig.md)
left/camera_ingest:
  image_raw: /left_camera/image_raw
  camera_info_raw: /left_camera/camera_info
center/camera_ingest:
  image_raw: /center_camera/image_raw
  camera_info_raw: /center_camera/camera_info
right/camera_ingest:
  image_raw: /right_camera/image_raw
  camera_info_raw: /right_camera/camera_info
indicator_fusion:
  odom: /odom            # the base's odometry (speed for the safety indicators)
drive_controller:
  cmd_vel: /cmd_vel      # the base's velocity input (e.g. /diff_drive_controller/cmd_vel)
  enable: /enable
  estop: /estop
# route_command:
#   route_map: /route_map  # a 50x50 mono8 route crop from your navigation stack
# or, from a nav2 global plan (nav_msgs/Path) and the odometry:
# route_map_from_path:
#   plan: /plan
#   odom: /odom
# The small-computer graph (docs/speed.md): where the drivers publish sensor_msgs/Image,
# perception can read them itself (it converts, resizes and scales the intrinsics); a
# camera whose perception input is remapped here starts no camera_ingest. In place of the
# three camera_ingest entries above:
# perception:
#   left/image: /left_camera/image_raw
#   left/camera_info: /left_camera/camera_info
#   center/image: /center_camera/image_raw
#   center/camera_info: /center_camera/camera_info
#   right/image: /right_camera/image_raw
#   right/camera_info: /right_camera/camera_info
