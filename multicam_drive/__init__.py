"""multicam_drive: the package's one import root.

``core`` is the ROS-free math (numpy and OpenCV only), ``sim`` the MuJoCo simulator, ``graph``
the node table and process supervisor, ``tools`` the `multicam-drive` CLI, ``bags`` rosbag2
IO; ``drive_nodes``, ``msg_bridges`` and ``models`` install here from their top-level folders
(setup.py ``package_dir``), so a user's site-packages never gets a package named ``models``.
docs/architecture.md has the import rules.
"""

__version__ = '0.1.0'
