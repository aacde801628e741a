"""ROS 2 layer: nodes and message conversions; rclpy is imported only here."""
