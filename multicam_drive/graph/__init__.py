"""The node graph, ROS-free: what a configuration starts and how it is supervised.

- :mod:`.specs`: which processes (console script + ``--ros-args``) the demo, the benchmark
  and a robot start (``sim_graph``, ``eval_graph``, ``robot_graph``), so ``demo``,
  ``evaluate``, ``up`` and ``launch/drive.launch.py`` always start the same graph;
- :mod:`.wait`: the simulator's start hold (which topics, how many readers);
- :mod:`.params`: params files, validated against the nodes' own parameter tables;
- :mod:`.supervisor`: starting, watching and stopping the node processes.

Every public name is re-exported here (``from multicam_drive import graph``; ``graph.X``).
"""
from multicam_drive.graph.params import (  # noqa: F401
    check_param,
    config_path,
    load_params_file,
    load_robot_config,
    node_schema,
)
from multicam_drive.graph.specs import (  # noqa: F401
    CAMERAS,
    COMMON_PARAMS,
    DRIVERS,
    E2E_POLICIES,
    EVAL_POLICIES,
    GT_REMAPS,
    NAMESPACES,
    OPTIONAL_PROCESSES,
    PARAM_NODES,
    POLICY_CAMERAS,
    ROBOT_NODES,
    ROBOT_PROCESSES,
    ConfigError,
    DemoConfig,
    EvalConfig,
    NodeSpec,
    RobotConfig,
    eval_graph,
    robot_graph,
    ros_params_yaml,
    sim_graph,
    sim_time_nodes,
    sim_watch,
    write_ros_params,
)
from multicam_drive.graph.supervisor import (  # noqa: F401
    ProcessGroup,
    StartError,
    ros_env,
    rss_mb,
)
from multicam_drive.graph.wait import (  # noqa: F401
    parse_topic_count,
    parse_wait_topics,
    wait_params,
)
