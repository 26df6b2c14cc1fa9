"""The world: drifting fields, formation shapes, scenarios, and the reference simulator."""

from zo_msgs_py.environment import scrub_sys_path

scrub_sys_path()  # before anything imports rclpy: a sourced system ROS must not shadow ours
