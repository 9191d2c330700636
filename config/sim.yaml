# Node parameters for `multicam-drive demo` (the simulator graph). A normal ROS 2 params file
# passed to every demo process with --params-file; the demo's own options (--seed,
# --scenario, --task, --duration, --mode, ...) are given with -p and win over these.
# Keys: `node` (root namespace), `/ns/node`, `/**/node`, `/**`.

sim_vehicle:
  ros__parameters:
    width: 160             # camera size = the model input size
    height: 128
    dt: 0.05               # s per simulation step (20 Hz cameras)
    randomize: true        # domain randomisation of colours and light
    gps_noise_m: 1.0       # noise of the GPS behind the route map
    lockstep_timeout: 0.5  # wall s without cmd_vel before a zero-command step
    wait_subscribers: 0    # hold the first frame until this many matched subscribers
                           # (the demo sets it, and wait_topics with per-topic counts)
    rate_hz: 20.0          # realtime mode step rate
    stereo: false          # also publish the forward stereo pair (stereo/left|right/...)

indicator_fusion:
  ros__parameters:
    image_height: 128
    stamp_tolerance: 0.05
    side_timeout: 0.5

drive_controller:
  ros__parameters:
    v_max: 1.0             # m/s (the simulator's robot: up to 1.5)
    max_yaw_rate: 1.5
    timeout: 0.5

e2e_policy:                # the benchmark's end-to-end baselines (`policy` is set per graph)
  ros__parameters:
    v_max: 1.0             # m/s, the same top speed as drive_controller's
    max_yaw_rate: 1.5
    timeout: 0.5

/**/perception:
  ros__parameters:
    debug: false
