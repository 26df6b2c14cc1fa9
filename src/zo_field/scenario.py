"""The scenario file: one YAML schema for the reference simulator and the ROS system.

Example (``src/zo_field/scenarios/default.yaml`` is the paper's setting)::

    name: default
    dimension: 2
    seed: 0
    iterations: 3000
    dt: 0.1                      # simulated seconds per iteration (/clock)
    formation: {shape: hexagon_centre, side: 4.0}
    field:
      kind: quadratic            # quadratic | sinusoidal | plume
      Q: [[3.89, 0.45], [0.45, 5.86]]
      path: {kind: circle, centre: [0, 0], radius: 10, speed: 0.05}
    algorithm: {lambda0: 1.0, phi_bound: 1.0, c: 100.0, ...}
    initial: {kind: random_box, low: [-30, -30], high: [-10, -10], min_separation: 1.5}

:func:`load` / :func:`parse` validate everything before anything runs: an unknown key,
a wrong type or a bad value raises :class:`ScenarioError`, whose message names the key
(dotted path) and the value.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from zo_agent.formation import SIGMAS, PotentialParams, laplacian_lipschitz
from zo_agent.step import AgentParams
from zo_field import fields, shapes

FloatArray = npt.NDArray[np.float64]

_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
_MISSING = object()


class ScenarioError(ValueError):
    """A scenario file is malformed or inconsistent; the message names key and value."""


class _Section:
    """Typed access to one mapping of the file, remembering which keys were read."""

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, Mapping):
            where = f"scenario key '{path}'" if path else "a scenario document"
            raise ScenarioError(f"{where} must be a mapping, got {data!r}")
        self.data = data
        self.path = path
        self.read: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def get(self, name: str, kind: str, default: Any = _MISSING,
            check: Callable[[Any], bool] | None = None, why: str = "") -> Any:
        self.read.add(name)
        if name not in self.data:
            if default is _MISSING:
                raise ScenarioError(f"scenario key '{self.key(name)}' is required")
            return default
        value = self.data[name]
        converted = _convert(value, kind, self.key(name))
        if check is not None and not check(converted):
            raise ScenarioError(f"scenario key '{self.key(name)}' must be {why}, got {value!r}")
        return converted

    def positive(self, name: str, default: float) -> float:
        """A number > 0."""
        return float(self.get(name, "float", default, check=_positive, why="> 0"))

    def section(self, name: str, default: Any = _MISSING) -> _Section:
        self.read.add(name)
        if name not in self.data:
            if default is _MISSING:
                raise ScenarioError(f"scenario key '{self.key(name)}' is required")
            return _Section(default, self.key(name))
        return _Section(self.data[name], self.key(name))

    def done(self) -> None:
        unknown = sorted(set(map(str, self.data)) - self.read)
        if unknown:
            raise ScenarioError(
                f"unknown scenario key '{self.key(unknown[0])}' "
                f"(known here: {sorted(self.read)})"
            )


def _convert(value: Any, kind: str, key: str) -> Any:
    def bad(expected: str) -> ScenarioError:
        return ScenarioError(f"scenario key '{key}' must be {expected}, got {value!r}")

    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("an integer")
        return value
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("a number")
        if not math.isfinite(value):
            raise bad("a finite number")
        return float(value)
    if kind == "bool":
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise bad("a string")
        return value
    if kind in ("vector", "matrix"):
        arr = value
        if not isinstance(arr, list) or not arr:
            raise bad("a non-empty list")
        rows = arr if kind == "matrix" else [arr]
        for row in rows:
            if not isinstance(row, list) or not row:
                raise bad("a list of lists" if kind == "matrix" else "a list of numbers")
            for v in row:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise bad("finite numbers")
        if len({len(r) for r in rows}) != 1:
            raise bad("rows of equal length")
        return np.asarray(arr, dtype=np.float64)
    raise AssertionError(kind)


def _positive(v: float) -> bool:
    return v > 0.0


@dataclass(frozen=True)
class Scenario:
    """A validated scenario.

    Attributes:
        name: Run name (also the output folder name).
        dimension: d.
        seed: Seed of every random choice.
        iterations: Number of iterations K.
        dt: Simulated seconds per iteration.
        formation: The validated formation.
        field: The drifting field.
        agent: Every agent's constants (the same for all agents).
        initial: Initial positions, shape (n, d).
        raw: The parsed YAML, as loaded.
    """

    name: str
    dimension: int
    seed: int
    iterations: int
    dt: float
    formation: shapes.Formation
    field: fields.Field
    agent: AgentParams
    initial: FloatArray
    raw: dict[str, Any]

    @property
    def n(self) -> int:
        return self.formation.n


def _path(sec: _Section, d: int) -> fields.Path:
    kind = sec.get("kind", "str", check=lambda v: v in ("circle", "line", "waypoints"),
                   why="one of circle, line, waypoints")
    speed = sec.get("speed", "float", check=lambda v: v >= 0.0, why="≥ 0")
    path: fields.Path
    try:
        if kind == "circle":
            centre = sec.get("centre", "vector", np.zeros(d))
            path = fields.CirclePath(tuple(centre.tolist()),
                                     sec.get("radius", "float", check=_positive, why="> 0"),
                                     speed, sec.get("phase", "float", 0.0))
        elif kind == "line":
            path = fields.LinePath(tuple(sec.get("start", "vector").tolist()),
                                   tuple(sec.get("direction", "vector").tolist()), speed)
        else:
            wp = sec.get("waypoints", "matrix")
            path = fields.WaypointPath(tuple(map(tuple, wp.tolist())), speed,
                                       sec.get("loop", "bool", False))
    except fields.FieldError as exc:
        raise ScenarioError(f"scenario key '{sec.path}': {exc}") from exc
    sec.done()
    if path.dimension != d:
        raise ScenarioError(
            f"scenario key '{sec.path}' is in {path.dimension} dimensions but dimension is {d}"
        )
    return path


def _field(sec: _Section, d: int) -> fields.Field:
    kind = sec.get("kind", "str", check=lambda v: v in ("quadratic", "sinusoidal", "plume"),
                   why="one of quadratic, sinusoidal, plume")
    path = _path(sec.section("path"), d)
    field: fields.Field
    try:
        if kind == "quadratic":
            q = sec.get("Q", "matrix")
            if q.shape != (d, d):
                raise ScenarioError(
                    f"scenario key '{sec.key('Q')}' must be {d}×{d}, got {q.tolist()!r}"
                )
            field = fields.QuadraticField(q, path)
        elif kind == "sinusoidal":
            field = fields.SinusoidalPLField(path, sec.get("scale", "float", 1.0))
        else:
            field = fields.PlumeField(
                path,
                amplitude=sec.get("amplitude", "float", 100.0),
                width_along=sec.get("width_along", "float", 6.0),
                width_across=sec.get("width_across", "float", 3.0),
                background=sec.get("background", "float", 0.05),
            )
    except fields.FieldError as exc:
        raise ScenarioError(f"scenario key '{sec.path}': {exc}") from exc
    sec.done()
    return field


def _formation(sec: _Section, d: int) -> shapes.Formation:
    shape = sec.get("shape", "str", check=lambda v: v in shapes.SHAPES,
                    why=f"one of {', '.join(shapes.SHAPES)}")
    try:
        if shape == "custom":
            pos = sec.get("positions", "matrix")
            edges = sec.get("edges", "matrix")
            if edges.shape[1] != 2 or np.any(edges != np.round(edges)):
                raise ScenarioError(
                    f"scenario key '{sec.key('edges')}' must be pairs of agent indices, "
                    f"got {sec.data['edges']!r}"
                )
            form = shapes.custom(pos, [(int(e[0]), int(e[1])) for e in edges])
        else:
            side = sec.get("side", "float", 4.0, check=_positive, why="> 0")
            rings = sec.get("rings", "int", 2, check=lambda v: 1 <= v <= 10, why="in 1..10")
            form = shapes.build(shape, side=side, rings=rings)
        sec.done()
        shapes.validate(form)
    except shapes.FormationError as exc:
        raise ScenarioError(f"scenario key '{sec.path}': {exc}") from exc
    if form.dimension != d:
        raise ScenarioError(
            f"scenario key '{sec.key('shape')}' = {shape!r} is a {form.dimension}-D formation "
            f"but dimension is {d}"
        )
    return form


def _agent(sec: _Section, field: fields.Field, form: shapes.Formation) -> AgentParams:
    lip = sec.positive("lipschitz", field.lipschitz)
    lip_phi = sec.positive("lipschitz_phi", laplacian_lipschitz(
        [list(n) for n in form.neighbours]))
    try:
        pot = PotentialParams(
            kind=sec.get("potential", "str", "barrier",
                         check=lambda v: v in ("barrier", "exponential"),
                         why="'barrier' or 'exponential'"),
            r_safe=sec.positive("r_safe", 1.0),
            margin=sec.positive("barrier_margin", 1.5),
            offset=sec.positive("barrier_offset", 1.0),
        )
        params = AgentParams(
            lipschitz=lip,
            lipschitz_phi=lip_phi,
            lambda0=sec.get("lambda0", "float", 1.0, check=lambda v: 0.0 <= v <= 1.0,
                            why="in [0, 1]"),
            phi_bound=sec.positive("phi_bound", 1.0),
            sigma=sec.get("sigma", "str", "square", check=lambda v: v in SIGMAS,
                          why=f"one of {sorted(SIGMAS)}"),
            c=sec.positive("c", 100.0),
            potential=pot,
            sensing_radius=sec.positive("sensing_radius", 4.0),
            step_fraction=sec.get("step_fraction", "float", 0.45,
                                  check=lambda v: 0.0 <= v < 0.5, why="in [0, 0.5)"),
            formation=sec.get("formation_control", "bool", True),
            min_distance=sec.positive("min_distance", 1e-6),
            cond_limit=sec.get("cond_limit", "float", 1e4,
                               check=lambda v: v > 1.0, why="> 1"),
        )
    except ValueError as exc:
        if isinstance(exc, ScenarioError):
            raise
        raise ScenarioError(f"scenario key '{sec.path}': {exc}") from exc
    sec.done()
    return params


def _initial(sec: _Section, n: int, d: int, seed: int, r_safe: float) -> FloatArray:
    kind = sec.get("kind", "str", check=lambda v: v in ("random_box", "given"),
                   why="'random_box' or 'given'")
    if kind == "given":
        pos = sec.get("positions", "matrix")
        if pos.shape != (n, d):
            raise ScenarioError(
                f"scenario key '{sec.key('positions')}' must be {n}×{d} (n agents × d), "
                f"got shape {pos.shape}"
            )
        sec.done()
        return np.asarray(pos)
    low = sec.get("low", "vector")
    high = sec.get("high", "vector")
    sep = sec.get("min_separation", "float", 1.5 * r_safe,
                  check=lambda v: v > r_safe, why=f"> r_safe = {r_safe}")
    sec.done()
    for key, v in (("low", low), ("high", high)):
        if v.shape != (d,):
            raise ScenarioError(f"scenario key '{sec.key(key)}' must have {d} entries, "
                                f"got {v.tolist()!r}")
    if np.any(high <= low):
        raise ScenarioError(f"scenario key '{sec.key('high')}' must exceed low "
                            f"{low.tolist()} everywhere, got {high.tolist()!r}")
    rng = np.random.default_rng(seed)
    pts: list[FloatArray] = []
    for _ in range(10000 * n):
        p = rng.uniform(low, high)
        if all(np.linalg.norm(p - q) >= sep for q in pts):
            pts.append(p)
            if len(pts) == n:
                return np.asarray(pts)
    raise ScenarioError(
        f"scenario key '{sec.path}': cannot place {n} agents {sep} apart in the box "
        f"{low.tolist()}..{high.tolist()}"
    )


def parse(data: Any, *, source: str = "scenario") -> Scenario:
    """Validate a parsed YAML document and build the scenario.

    Args:
        data: The document (a mapping).
        source: Where it came from, for messages.

    Raises:
        ScenarioError: Naming the first bad key and its value.
    """
    top = _Section(data, "")
    name = top.get("name", "str", check=lambda v: bool(_NAME_RE.match(v)),
                   why="a name of letters, digits, '_', '-' or '.'")
    d = top.get("dimension", "int", check=lambda v: v in (2, 3), why="2 or 3")
    seed = top.get("seed", "int", 0, check=lambda v: v >= 0, why="≥ 0")
    iterations = top.get("iterations", "int", check=lambda v: v >= 1, why="≥ 1")
    dt = top.get("dt", "float", 0.1, check=_positive, why="> 0")
    form = _formation(top.section("formation"), d)
    n_declared = top.get("agents", "int", form.n, check=lambda v: v >= 1, why="≥ 1")
    if n_declared != form.n:
        raise ScenarioError(
            f"scenario key 'agents' = {n_declared} but formation "
            f"'{form.name}' has {form.n} agents"
        )
    field = _field(top.section("field"), d)
    agent = _agent(top.section("algorithm", {}), field, form)
    initial = _initial(top.section("initial"), form.n, d, seed, agent.potential.r_safe)
    top.done()
    del source
    return Scenario(name, d, seed, iterations, dt, form, field, agent, initial, dict(data))


def load(path: str | FsPath) -> Scenario:
    """Read and validate a scenario file.

    Raises:
        ScenarioError: If the file is missing, not YAML, or invalid.
    """
    p = FsPath(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario file {str(p)!r}: {exc.strerror}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(f"scenario file {str(p)!r} is not valid YAML: {exc}") from exc
    return parse(data, source=str(p))


def builtin(name: str = "default") -> FsPath:
    """Path of a scenario shipped with the package (``src/zo_field/scenarios``)."""
    ref = resources.files("zo_field") / "scenarios" / f"{name}.yaml"
    return FsPath(str(ref))
