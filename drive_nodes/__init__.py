"""drive_nodes: one thin rclpy node per file. No algorithm lives here: parameters, QoS,
subscriptions, one call into the core, publish."""
