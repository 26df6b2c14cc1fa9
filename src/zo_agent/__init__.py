"""One agent of the zeroth-order formation: the pure numpy core and (later) its rclpy node.

The core modules (:mod:`zo_agent.estimator`, :mod:`zo_agent.formation`,
:mod:`zo_agent.step`, :mod:`zo_agent.certificates`) never import rclpy; a test checks it.
"""

from zo_msgs_py.environment import scrub_sys_path

scrub_sys_path()  # before anything imports rclpy: a sourced system ROS must not shadow ours
