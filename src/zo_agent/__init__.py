"""One agent of the zeroth-order formation: the pure numpy core and (later) its rclpy node.

The core modules (:mod:`zo_agent.estimator`, :mod:`zo_agent.formation`,
:mod:`zo_agent.step`, :mod:`zo_agent.certificates`) never import rclpy; a test checks it.
"""
