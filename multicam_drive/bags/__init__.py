"""rosbag2 files without a ROS install: reading, writing and play scheduling (rosbag2.py,
no rclpy), and the rclpy player and recorder that `multicam-drive bag` runs."""
