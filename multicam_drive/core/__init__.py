"""The ROS-free core: geometry, scans, indicators, fusion, the controller law, the
end-to-end policies' preprocessing and frame sources. numpy and OpenCV only: no rclpy, torch
or onnxruntime (ruff enforces it, see ruff.toml here)."""
