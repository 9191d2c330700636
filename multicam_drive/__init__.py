"""multicam_drive: the ROS-free core of the package (indicators, controller law, geometry,
simulator, metrics, dataset tools) and the `multicam-drive` CLI.

Nothing in this package imports rclpy or message types; nodes live in `drive_nodes`, message
layouts in `msg_bridges`, networks and inference in `models`.
"""

__version__ = '0.1.0'
