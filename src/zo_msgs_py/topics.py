"""Every topic name and its message type, in one place.

Each agent i lives in the namespace ``/agent_i``:

============================  ==================================  =========================
topic                         type                                publisher → subscribers
============================  ==================================  =========================
``/agent_i/pose``             ``geometry_msgs/msg/PointStamped``  hub → field, agent i,
                                                                  i's neighbours
``/agent_i/measurement``      ``sensor_msgs/msg/Temperature``     field → agent i, i's
                                                                  neighbours
``/agent_i/proximity``        ``geometry_msgs/msg/PoseArray``     hub → agent i
``/agent_i/cmd_vel``          ``geometry_msgs/msg/TwistStamped``  agent i → hub
``/agent_i/telemetry``        ``sensor_msgs/msg/JointState``      agent i → (recorded)
``/field/minimiser``          ``geometry_msgs/msg/PointStamped``  field → hub (ground truth)
``/field/min_value``          ``sensor_msgs/msg/Temperature``     field → hub (ground truth)
``/clock``                    ``rosgraph_msgs/msg/Clock``         hub → every node
``/markers``                  ``visualization_msgs/msg/MarkerArray``  hub → Foxglove, RViz
``/diagnostics``              ``diagnostic_msgs/msg/DiagnosticArray``  every node → hub
============================  ==================================  =========================

Choices:

* Every message of iteration k carries ``header.stamp`` = k · dt (simulated time), which is
  how a node knows which iteration a message belongs to.
* The measurement is ``sensor_msgs/msg/Temperature``: the simplest stamped float64 of
  common_interfaces (``temperature`` = f_k(x_i), ``variance`` = 0 for a noise-free oracle).
  The field is not a temperature; the type was chosen because every tool plots it.
* The command is ``TwistStamped`` with ``linear`` = u_k / dt, so a velocity-controlled robot
  driver could take it; the hub integrates x_{k+1} = x_k + linear · dt.
* The range sensor is a ``PoseArray`` in the frame ``agent_i`` (axes parallel to ``world``):
  each pose's position is x_j − x_i of one agent within the sensing radius.
* Telemetry is a ``JointState`` whose ``name`` lists :data:`TELEMETRY_FIELDS` and whose
  ``position`` holds their values: named in ``ros2 topic echo``, plottable by index.
* Readiness and faults go to ``/diagnostics`` (the ROS convention).
"""

from __future__ import annotations

WORLD_FRAME = "world"

CLOCK = "/clock"
MARKERS = "/markers"
DIAGNOSTICS = "/diagnostics"
ROSOUT = "/rosout"
PARAMETER_EVENTS = "/parameter_events"
FIELD_MINIMISER = "/field/minimiser"
FIELD_MIN_VALUE = "/field/min_value"

POSE_TYPE = "geometry_msgs/msg/PointStamped"
MEASUREMENT_TYPE = "sensor_msgs/msg/Temperature"
PROXIMITY_TYPE = "geometry_msgs/msg/PoseArray"
COMMAND_TYPE = "geometry_msgs/msg/TwistStamped"
TELEMETRY_TYPE = "sensor_msgs/msg/JointState"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
MARKERS_TYPE = "visualization_msgs/msg/MarkerArray"
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
ROSOUT_TYPE = "rcl_interfaces/msg/Log"
PARAMETER_EVENTS_TYPE = "rcl_interfaces/msg/ParameterEvent"
#: Every type above.
TOPIC_TYPES = (POSE_TYPE, MEASUREMENT_TYPE, PROXIMITY_TYPE, COMMAND_TYPE, TELEMETRY_TYPE,
               CLOCK_TYPE, MARKERS_TYPE, DIAGNOSTICS_TYPE, ROSOUT_TYPE, PARAMETER_EVENTS_TYPE)

#: Node names: agents are ``/agent_i/agent``, the others are at the root.
AGENT_NODE = "agent"
FIELD_NODE = "field"
HUB_NODE = "hub"

#: Scalar telemetry values, in order, followed by Λ and ∇φ components (see
#: :func:`telemetry_names`).
TELEMETRY_SCALARS = ("lambda", "alpha", "alpha_eff", "phi", "delta", "delta_bar", "status",
                     "n_used", "refused", "timeouts", "rogue_topics")


def namespace(agent: int) -> str:
    """The namespace of agent ``agent``: ``/agent_<id>``."""
    if agent < 0:
        raise ValueError(f"agent id must be ≥ 0, got {agent}")
    return f"/agent_{agent}"


def agent_frame(agent: int) -> str:
    """The frame of agent ``agent``'s range sensor."""
    return f"agent_{agent}"


def pose(agent: int) -> str:
    return f"{namespace(agent)}/pose"


def measurement(agent: int) -> str:
    return f"{namespace(agent)}/measurement"


def proximity(agent: int) -> str:
    return f"{namespace(agent)}/proximity"


def command(agent: int) -> str:
    return f"{namespace(agent)}/cmd_vel"


def telemetry(agent: int) -> str:
    return f"{namespace(agent)}/telemetry"


def agent_node_fqn(agent: int) -> str:
    """Fully qualified name of agent ``agent``'s node (the key in a parameters file)."""
    return f"{namespace(agent)}/{AGENT_NODE}"


def telemetry_names(dimension: int) -> list[str]:
    """Names of the telemetry values: the scalars, then Λ and ∇φ per axis."""
    axes = "xyz"[:dimension]
    return [*TELEMETRY_SCALARS, *(f"grad_est_{a}" for a in axes),
            *(f"grad_phi_{a}" for a in axes)]


#: Real-time telemetry names after :func:`telemetry_names`: the seconds the step's velocity
#: is held for, and the tick of each input the step used (``INPUT_LEFT_OUT`` if none).
REALTIME_TELEMETRY = ("step_period", "input_self", "input_proximity")
INPUT_LEFT_OUT = -1


def input_name(agent: int) -> str:
    """The real-time telemetry name of the tick of agent ``agent``'s pose and reading."""
    return f"input_agent_{agent}"


def all_topics(n: int) -> dict[str, str]:
    """Every topic of a run with n agents → its type (what the hub records)."""
    out = {CLOCK: CLOCK_TYPE, MARKERS: MARKERS_TYPE, DIAGNOSTICS: DIAGNOSTICS_TYPE,
           ROSOUT: ROSOUT_TYPE, PARAMETER_EVENTS: PARAMETER_EVENTS_TYPE,
           FIELD_MINIMISER: POSE_TYPE, FIELD_MIN_VALUE: MEASUREMENT_TYPE}
    for i in range(n):
        out[pose(i)] = POSE_TYPE
        out[measurement(i)] = MEASUREMENT_TYPE
        out[proximity(i)] = PROXIMITY_TYPE
        out[command(i)] = COMMAND_TYPE
        out[telemetry(i)] = TELEMETRY_TYPE
    return out
