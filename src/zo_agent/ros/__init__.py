"""The agent's rclpy node: topics in, :func:`zo_agent.core.step.agent_step`, topics out."""
