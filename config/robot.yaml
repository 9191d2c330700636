# multicam_drive on a real robot: a plain ROS 2 params file (node: ros__parameters: {...}),
# read by every node itself (`--ros-args --params-file <this file>`). Start the whole graph with
#   multicam-drive up --params config/robot.yaml --remaps config/robot_remaps.yaml
#   ros2 launch multicam_drive drive.launch.py params_file:=<this file> remaps_file:=<remaps>
# Topic remaps (which driver topic each camera reads, where cmd_vel goes, the route_map
# source that switches route_command on) live in robot_remaps.yaml: rcl aborts a node on any
# top-level section of a params file that is not a node's parameters.
# Keys: `node` (root namespace), `/ns/node`, `/**/node` (any namespace), `/**`. This file
# uses `/**/node` throughout, so its values reach the nodes under any namespace (the
# launch file's namespace:=, `-r __ns:=`).
# The graph: camera_ingest x3 (namespaces left, center, right) -> perception (role all)
# -> indicator_fusion -> drive_controller -> cmd_vel; route_command only when the remaps file
# names its route_map source (without one, fusion's route command defaults to go_forward),
# and route_map_from_path before it when the remaps file names its plan (a nav2 global plan).
# `up` and the launch file check every value against the nodes' own declared ranges before
# anything starts.

# --- cameras: one camera_ingest per camera, resizing to the model input ----------------
/**/camera_ingest:
  ros__parameters:
    source: topic          # 'topic' (a driver's image_raw), /dev/videoN, a video file, a folder
    transport: raw         # raw: sensor_msgs/Image; compressed: image_raw/compressed (JPEG)
    width: 160             # model input size (perception resizes anything else, slower)
    height: 128
    crop: false            # centre-crop to 160:128 before resizing (wide-angle drivers)

# --- perception: one process, one batched inference per stamp-matched triple ----------
/**/perception:
  ros__parameters:
    model: ''              # '' = the shipped weights/perception.onnx
    threads: 2             # ONNX Runtime intra-op threads
    stamp_tolerance: 0.02  # s: the three drivers' stamps of one triple may differ this much
    debug: false           # true: publish <cam>/debug_image overlays (costs CPU)

# --- route command (MapNet): runs only with a route_map source in robot_remaps.yaml -----
/**/route_command:
  ros__parameters:
    model: ''              # '' = the shipped weights/mapnet.onnx
    threads: 1
    runtime: onnxruntime   # MapNet is tiny: OpenVINO would add ~30 MB and save nothing

# --- route map from a nav2 plan: runs only when robot_remaps.yaml names its plan -------
/**/route_map_from_path:
  ros__parameters:
    rate_hz: 20.0          # most route maps a second (by odom stamps)
    odom_timeout: 0.5      # s, odometry older than this -> no route map
    plan_timeout: 0.0      # s, a plan received longer ago is stale (0: holds until the next)
    use_tf: true           # a plan in another frame than odom's (nav2: map) is moved into
                           # odom's by tf, looked up at each update (tf2_ros of the ROS install)
    # Without tf: the fixed pose of frame transform_from in transform_to (it wins over tf)
    transform_from: ''     # e.g. map
    transform_to: ''       # e.g. odom
    transform_x: 0.0       # m
    transform_y: 0.0       # m
    transform_yaw: 0.0     # rad

# --- fusion: the navigation indicators ---------------------------------------------------
/**/indicator_fusion:
  ros__parameters:
    image_height: 128      # must equal camera_ingest height (the model input height)
    stamp_tolerance: 0.05  # s, max stamp difference of matched camera results
    side_timeout: 0.5      # s, a silent side camera -> center-only rule
    command_timeout: 2.0   # s, route command older than this -> go_forward
    odom_timeout: 0.5      # s, odometry older than this -> assumed_speed
    assumed_speed: 0.5     # m/s used without odometry (high = cautious)
    reference_rig: true    # rows read at the simulated rig's distances, whatever the mount
                           # height, FOV and pitch: the thresholds below keep their metres
    # Algorithm 1 runs here, once a frame; drive_controller acts on the published decision
    sigma: 0.5             # Lc below this -> obstacle avoidance
    m_eps: 0.1             # M_l or M_r above this -> the navigation branch
    avoid_hold: 0.1        # avoid keeps its side unless the other's mean(W2) leads by more
    nav_bearing: 60.0      # a turn begins once the turn side's best window is this many deg
                           # off the heading (the side road beside, not the lane ahead)
    nav_follow_net: 1.0    # a turn steers at least this much of the network's steering when
                           # it points to the turn side (the lane bending into the side road)
    nav_slow: 0.5          # a turn drives at Lc * (1 - nav_slow * |steering|): sharp turns slower
    nav_turn_hold: 0.5     # s: a turn navigated this recently may resume past nav_bearing,
                           # and an avoid branch entered from it keeps the turn's side
    avoid_after: 0.3       # s: avoid only once Lc stays under sigma this long (a car ahead
                           # at the robot's speed flickers across sigma: follow it)

# --- controller: output limits + safety on fusion's decision ------------------------------
/**/drive_controller:
  ros__parameters:
    v_max: 0.5             # m/s at Lc = 1: start slow on a real robot
    max_yaw_rate: 1.0      # rad/s at steering 1
    max_accel: 0.5         # m/s^2
    max_decel: 1.5         # m/s^2
    timeout: 0.5           # s, stale inputs -> zero velocity
    stamped: false         # true: geometry_msgs/TwistStamped (e.g. ros2_control diff drive)
    start_enabled: false   # drive only after `std_msgs/Bool true` on /enable
    zero_while_disabled: false  # false: disabled / e-stopped -> one zero twist, then cmd_vel
                                # is left to teleop or nav2; true: zeros at rate_hz
