# A rig the shipped weights were not trained for (multicam-drive ... --domain shifted --rig
# config/rig_shifted.yaml, docs/own_robot.md): lower, wider cameras with the side cameras
# turned less far out than the simulated rig's (config/rig_sim.yaml: 0.5 m, 60 deg, +-60 deg).
# Format: docs/rig.md. Pitch omitted: each camera is pitched so the flat-ground horizon lies
# on the image's top-quarter line, as the simulator mounts them.
base_frame: base_link
cameras:
  left:
    frame_id: left_camera
    position_m: [0.0, 0.0, 0.30]
    yaw_deg: 55.0
    hfov_deg: 70.0
  center:
    frame_id: center_camera
    position_m: [0.0, 0.0, 0.30]
    yaw_deg: 0.0
    hfov_deg: 70.0
  right:
    frame_id: right_camera
    position_m: [0.0, 0.0, 0.30]
    yaw_deg: -55.0
    hfov_deg: 70.0
