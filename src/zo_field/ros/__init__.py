"""The world's rclpy nodes: the field node and the hub (with its live view)."""
