"""multicam_drive on a real robot (ROS 2 install): the same graph as `multicam-drive up`.

    ros2 launch multicam_drive drive.launch.py params_file:=/path/to/robot.yaml

The processes come from multicam_drive.graph.robot_graph (the one table `up` uses too):
camera_ingest x3 in namespaces left / center / right, perception (role all),
route_command (only when the file's remap: section names a route_map source),
indicator_fusion, drive_controller. The params file is validated first (unknown nodes or
out-of-range values stop the launch with one error naming the file and key); the nodes get
a copy without the remap: section, which rcl would refuse.
"""
import os
import tempfile

from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription
from multicam_drive import graph


def _default_params() -> str:
    try:
        from ament_index_python.packages import get_package_share_directory

        return os.path.join(get_package_share_directory('multicam_drive'), 'config',
                            'robot.yaml')
    except Exception:  # noqa: BLE001 - not an ament install: the source tree's copy
        return str(graph.config_path('robot.yaml'))


def _nodes(context, *args, **kwargs):
    path = LaunchConfiguration('params_file').perform(context)
    try:
        cfg = graph.load_robot_config(path)
    except graph.ConfigError as exc:
        raise RuntimeError(f'multicam_drive: {exc}') from None
    ros_file = str(graph.write_ros_params(cfg, tempfile.mkdtemp(prefix='multicam_drive_')))
    return [Node(package='multicam_drive', executable=s.script, name=s.script,
                 namespace=s.namespace or '', parameters=[*s.params_files, s.params],
                 remappings=s.remaps, output='screen', emulate_tty=True)
            for s in graph.robot_graph(cfg, ros_file)]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=_default_params(),
                              description='robot params file (config/robot.yaml format)'),
        OpaqueFunction(function=_nodes),
    ])
