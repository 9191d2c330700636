"""multicam_drive on a real robot (ROS 2 install): the same graph as `multicam-drive up`.

    ros2 launch multicam_drive drive.launch.py params_file:=/path/to/robot.yaml \
        remaps_file:=/path/to/robot_remaps.yaml namespace:=robot1 use_sim_time:=false

Arguments (defaults: the installed config/robot.yaml and config/robot_remaps.yaml, no
namespace, wall time):
- ``params_file``: a plain ROS 2 params file, given to every node as it is validated;
- ``remaps_file``: ``{process: {from: to}}`` topic remaps; route_command starts only when it
  names its route_map source or route_map_from_path's plan;
- ``namespace``: pushed in front of every node's namespace (``/robot1/center/camera_ingest``);
  relative topics follow it, absolute ones in the remaps file stay where they are;
- ``use_sim_time``: true for a bag played with ``--clock`` or a simulator;
- ``rig_file``: the camera rig (docs/rig.md) for perception and indicator_fusion ('' = none:
  tf or the simulated rig);
- ``publish_rig_tf``: true also starts rig_tf, publishing ``rig_file`` on /tf_static (for
  rviz and tf; skip it when a URDF's robot_state_publisher already has the optical frames).

The processes come from multicam_drive.graph.robot_graph (the one table `up` uses too):
camera_ingest x3 in namespaces left / center / right, perception (role all),
route_map_from_path (only when the remaps file names its plan: a nav2 global plan drawn as
the route map, moved into odom's frame by tf), route_command, indicator_fusion,
drive_controller, and rig_tf with ``publish_rig_tf``. Both files are validated first
(unknown nodes, processes or out-of-range values stop the launch with one error naming the
file and key).
"""
import tempfile

from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription
from multicam_drive import graph

BOOLS = {'true': True, 'false': False}


def _nodes(context, *args, **kwargs):
    path = LaunchConfiguration('params_file').perform(context)
    remaps = LaunchConfiguration('remaps_file').perform(context)
    push = LaunchConfiguration('namespace').perform(context)
    rig = LaunchConfiguration('rig_file').perform(context).strip()
    flags = {}
    for name in ('use_sim_time', 'publish_rig_tf'):
        text = LaunchConfiguration(name).perform(context).strip().lower()
        if text not in BOOLS:
            raise RuntimeError(f'multicam_drive: {name}:={text!r}: must be true or false')
        flags[name] = BOOLS[text]
    try:
        cfg = graph.load_robot_config(path, remaps)
        # the nodes read the validated copy: a node respawned later gets the values that
        # were checked, even if the file was edited since
        ros_file = graph.write_ros_params(cfg, tempfile.mkdtemp(prefix='multicam_drive_'))
        specs = graph.robot_graph(cfg, ros_file, push, flags['use_sim_time'], rig_file=rig,
                                  publish_rig_tf=flags['publish_rig_tf'])
    except ValueError as exc:           # graph.ConfigError (a file's key) or the namespace
        raise RuntimeError(f'multicam_drive: {exc}') from None
    return [Node(package='multicam_drive', executable=s.script, name=s.script,
                 namespace='/' + s.namespace if s.namespace else '',
                 parameters=[*s.params_files, s.params],
                 remappings=s.remaps, output='screen', emulate_tty=True)
            for s in specs]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=str(graph.config_path('robot.yaml')),
                              description='ROS params file (config/robot.yaml format)'),
        DeclareLaunchArgument('remaps_file',
                              default_value=str(graph.config_path('robot_remaps.yaml')),
                              description='topic remaps, {process: {from: to}} '
                              '(config/robot_remaps.yaml format)'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace pushed in front of every node'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='true: run on /clock (bag --clock, simulator)'),
        DeclareLaunchArgument('rig_file', default_value='',
                              description='camera rig file for perception and fusion '
                              "(docs/rig.md; '' = tf or the simulated rig)"),
        DeclareLaunchArgument('publish_rig_tf', default_value='false',
                              description='true: also publish rig_file on /tf_static (rig_tf)'),
        OpaqueFunction(function=_nodes),
    ])
