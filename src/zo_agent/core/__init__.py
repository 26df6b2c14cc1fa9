"""The algorithm of one agent, pure numpy (no rclpy): estimator, formation, certificates,
and the step that combines them."""
