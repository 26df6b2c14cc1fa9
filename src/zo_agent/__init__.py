"""One agent of the zeroth-order formation.

:mod:`zo_agent.core` is the algorithm, pure numpy, one equation per function: Λ
(:mod:`.core.estimator`), φ, λ and α (:mod:`.core.formation`), δ̄ and the recursive bound
(:mod:`.core.certificates`), and one agent's whole step (:mod:`.core.step`), shared by the
node, the simulator and ``zo-verify``. It never imports rclpy (a test checks it).
:mod:`zo_agent.ros` is the rclpy node that wires the step to its topics.

The public API is exported here: ``from zo_agent import agent_step, AgentParams``.
"""

from zo_msgs_py.environment import scrub_sys_path

scrub_sys_path()  # before anything imports rclpy: a sourced system ROS must not shadow ours

from zo_agent.core.estimator import EstimateStatus, GradientEstimate  # noqa: E402
from zo_agent.core.formation import PotentialParams  # noqa: E402
from zo_agent.core.step import (  # noqa: E402
    AgentParams,
    StepResult,
    accepted_step,
    agent_step,
    step_cap,
)

__all__ = ["AgentParams", "EstimateStatus", "GradientEstimate", "PotentialParams",
           "StepResult", "accepted_step", "agent_step", "step_cap"]
