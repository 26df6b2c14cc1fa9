"""The one table of the agent's algorithm parameters.

Each row says everything about one constant: its name (the ``algorithm:`` key of a
scenario and the agent node's ROS parameter alike), the :class:`~zo_agent.core.step.AgentParams`
attribute it sets, its default, its range, whether it may change while a run goes on, and one
line of documentation. The scenario schema, the node's parameter declarations (with their
``FloatingPointRange`` descriptors), the launcher's parameters file and ``zo-verify``'s
replay of run-time changes are all derived from it: adding a parameter is one row here and
the field of ``AgentParams`` that uses it.

Read-only parameters are those the world depends on as well as the agent: the hub senses
with ``sensing_radius`` and refuses commands longer than the step cap, which
``step_fraction`` and ``r_safe`` set. Changing them in one agent alone would split what the
agent and the hub believe, so the node refuses to (rclpy says "read-only").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from zo_agent.core.estimator import DEFAULT_COND_LIMIT, DEFAULT_MIN_DISTANCE
from zo_agent.core.formation import (
    DEFAULT_C,
    DEFAULT_LAMBDA0,
    DEFAULT_MARGIN,
    DEFAULT_OFFSET,
    DEFAULT_PHI_BOUND,
    DEFAULT_R_SAFE,
    POTENTIAL_KINDS,
    SIGMAS,
    WEIGHT_RULES,
)

#: Constants lie in [1/CONSTANT_LIMIT, CONSTANT_LIMIT]: outside it 1/L, 1/L_φ or
#: 2c/‖p‖² are no longer ordinary doubles.
CONSTANT_LIMIT = 1e9
#: Fraction of the free gap an agent may close in one step (as reproduced the paper's claims).
DEFAULT_STEP_FRACTION = 0.45
#: Range-sensor radius: the barrier covers every agent within it.
DEFAULT_SENSING_RADIUS = 4.0

Value = float | bool | str


@dataclass(frozen=True)
class ParameterSpec:
    """One algorithm constant (see the module docstring).

    Attributes:
        name: Scenario key under ``algorithm:`` and ROS parameter name.
        attr: The ``AgentParams`` attribute, dotted for the potential's (``potential.r_safe``).
        kind: ``float``, ``bool`` or ``str``.
        default: The default; None when the scenario derives it (from the field or graph).
        doc: One line for people (``ros2 param describe`` shows it).
        low, high: The range of a number (None: only the magnitude limit).
        open_low, open_high: Whether ``low`` / ``high`` themselves are excluded.
        choices: The values a string may take.
        runtime: Whether it may change while a run goes on (else read-only).
    """

    name: str
    attr: str
    kind: type
    default: Value | None
    doc: str
    low: float | None = None
    high: float | None = None
    open_low: bool = False
    open_high: bool = False
    choices: tuple[str, ...] = ()
    runtime: bool = True

    @property
    def positive(self) -> bool:
        return self.low == 0.0 and self.open_low and self.high is None

    @property
    def why(self) -> str:
        """The range in words, as an error message says it: ``> 0``, ``in [0, 0.5)``."""
        if self.choices:
            return f"one of {', '.join(self.choices)}"
        if self.kind is bool:
            return "true or false"
        if self.low is not None and self.high is not None:
            return (f"in {'(' if self.open_low else '['}{self.low:g}, {self.high:g}"
                    f"{')' if self.open_high else ']'}")
        if self.low is not None:
            return f"{'>' if self.open_low else '≥'} {self.low:g}"
        return "a number"

    def problem(self, value: object) -> str | None:
        """Why ``value`` is not acceptable (``"must be > 0"``), or None when it is."""
        if self.kind is bool:
            return None if isinstance(value, bool) else "must be true or false"
        if self.kind is str:
            if not isinstance(value, str):
                return "must be a string"
            return None if value in self.choices else f"must be {self.why}"
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return "must be a number"
        v = float(value)
        if not math.isfinite(v):
            return "must be a finite number"
        if abs(v) > CONSTANT_LIMIT:
            return f"must be of magnitude at most {CONSTANT_LIMIT:g}"
        if self.low is not None and (v < self.low or (self.open_low and v == self.low)):
            return f"must be {self.why}"
        if self.high is not None and (v > self.high or (self.open_high and v == self.high)):
            return f"must be {self.why}"
        if self.positive and v < 1.0 / CONSTANT_LIMIT:
            return f"must be at least {1.0 / CONSTANT_LIMIT:g}"
        return None

    def check(self, value: object) -> Value:
        """``value`` converted to the parameter's kind.

        Raises:
            ValueError: Naming the parameter and the value when it is not acceptable.
        """
        why = self.problem(value)
        if why is not None:
            raise ValueError(f"agent parameter {self.name} {why}, got {value!r}")
        return float(value) if self.kind is float else value  # type: ignore[arg-type,return-value]


def _positive(name: str, attr: str, default: float | None, doc: str,
              runtime: bool = True) -> ParameterSpec:
    return ParameterSpec(name, attr, float, default, doc, low=0.0, open_low=True, runtime=runtime)


#: Every algorithm constant, in the order the docs list them.
PARAMETERS: tuple[ParameterSpec, ...] = (
    _positive("lipschitz", "lipschitz", None,
              "L, Lipschitz constant of the gradient of f_k (Assumption 2); default: the field's"),
    _positive("lipschitz_phi", "lipschitz_phi", None,
              "L_phi of the formation gradient; default: 2 lambda_max(graph Laplacian)"),
    ParameterSpec("lambda0", "lambda0", float, DEFAULT_LAMBDA0,
              "nominal weight lambda0 of the gradient estimate against the formation term",
              low=0.0, high=1.0),
    _positive("phi_bound", "phi_bound", DEFAULT_PHI_BOUND,
              "Phi: the formation potential below which Theorem 2's step rule applies"),
    ParameterSpec("sigma", "sigma", str, "square", "sigma of the formation potential",
              choices=tuple(sorted(SIGMAS))),
    _positive("c", "c", DEFAULT_C, "Theorem 2's constant c (alpha <= 2c/|Lambda - grad phi|^2)"),
    ParameterSpec("potential", "potential.kind", str, "additive",
              "form of the collision term: additive (pairwise sum), barrier (ratio) or the "
              "paper's exponential", choices=POTENTIAL_KINDS),
    _positive("r_safe", "potential.r_safe", DEFAULT_R_SAFE,
              "safety distance r_safe: the barrier is infinite there", runtime=False),
    _positive("barrier_margin", "potential.margin", DEFAULT_MARGIN,
              "the barrier is inactive beyond r_safe + barrier_margin"),
    _positive("barrier_offset", "potential.offset", DEFAULT_OFFSET,
              "rho in (gamma + rho)/beta - rho: the barrier acts even when gamma = 0"),
    _positive("sensing_radius", "sensing_radius", DEFAULT_SENSING_RADIUS,
              "R_s: the range sensor reports every agent within it", runtime=False),
    ParameterSpec("step_fraction", "step_fraction", float, DEFAULT_STEP_FRACTION,
              "fraction of the free gap one step may close (0: no step cap)",
              low=0.0, high=0.5, open_high=True, runtime=False),
    ParameterSpec("weight", "weight", str, "paper",
                  "rule for lambda: the paper's gradient ratio, or potential: "
                  "min(lambda0, sigma(Phi)/sigma(phi)), which does not crawl far from the source",
                  choices=WEIGHT_RULES),
    ParameterSpec("formation_control", "formation", bool, True,
              "false runs lambda = 1 (no formation control, the paper's comparison)"),
    _positive("min_distance", "min_distance", DEFAULT_MIN_DISTANCE,
              "neighbours closer than this are coincident and left out of Lambda"),
    ParameterSpec("cond_limit", "cond_limit", float, DEFAULT_COND_LIMIT,
              "largest condition number of the neighbour geometry Lambda is computed from",
              low=1.0, open_low=True),
)
#: The table by name.
BY_NAME: dict[str, ParameterSpec] = {p.name: p for p in PARAMETERS}


def attribute(obj: object, path: str) -> Value:
    """``obj.potential.r_safe`` for the path ``potential.r_safe``."""
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj  # type: ignore[return-value]
