"""tf2_ros, where a ROS 2 install provides it: the nodes' one optional import of it.

tf2_ros (and tf2_msgs) have no PyPI wheel, so a pip-only install runs without tf: the rig
comes from camera_info and a rig file, a plan from a fixed transform. ``tf2_ros`` is None
then, and each node says which of its features that turns off.
"""
try:
    import tf2_ros
except ImportError:   # pragma: no cover - depends on the install
    tf2_ros = None

#: why a tf feature is off when ``tf2_ros`` is None
NOT_IMPORTABLE = 'tf2_ros is not importable (it comes with a ROS 2 install, not from PyPI)'
