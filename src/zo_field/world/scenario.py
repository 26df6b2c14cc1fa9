"""The scenario file: one YAML schema for the reference simulator and the ROS system.

Example (``src/zo_field/world/scenarios/default.yaml`` is the paper's setting)::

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

import copy
import dataclasses
import functools
import math
import operator
import os
import re
import reprlib
import shutil
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from importlib import resources
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from zo_agent.core.formation import laplacian_lipschitz
from zo_agent.core.params import CONSTANT_LIMIT, PARAMETERS
from zo_agent.core.step import AgentParams
from zo_field.world import fields, shapes
from zo_field.world.sensing import FAULT_KINDS, SensorFault, SensorModel
from zo_field.world.timing import MAX_RATE, RealtimeSettings

FloatArray = npt.NDArray[np.float64]

_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,99}$")
_MISSING = object()

#: Largest coordinate (box corners, given positions, paths, formation size) accepted: far
#: beyond any experiment, and small enough that f, distances and stamps stay finite.
WORLD_LIMIT = 1e6
#: Most agents one scenario may hold (the largest shipped lattice has 331).
MAX_AGENTS = 1000
#: A scenario file larger than this is not a scenario.
MAX_FILE_BYTES = 1_000_000
#: Simulated seconds must fit a ROS stamp (int32 seconds).
MAX_STAMP_SECONDS = 2**31 - 1
#: Longest time initial placement may search before it gives up.
PLACEMENT_SECONDS = 1.0


_SHORT = reprlib.Repr()
_SHORT.maxlevel, _SHORT.maxdict, _SHORT.maxlist, _SHORT.maxtuple = 3, 4, 6, 6
_SHORT.maxstring, _SHORT.maxother, _SHORT.maxlong = 48, 48, 24


def show(value: Any, limit: int = 80) -> str:
    """``repr(value)`` shortened (reprlib: bounded work even for huge or self-referencing
    YAML structures), at most ``limit`` characters: messages quote values, never dump them."""
    text = _SHORT.repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class ScenarioError(ValueError):
    """A scenario file is malformed or inconsistent; the message names key and value."""


class _Section:
    """Typed access to one mapping of the file, remembering which keys were read."""

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, Mapping):
            where = f"scenario key '{path}'" if path else "a scenario document"
            raise ScenarioError(f"{where} must be a mapping, got {show(data)}")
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
            raise ScenarioError(f"scenario key '{self.key(name)}' must be {why}, got {show(value)}")
        return converted

    def positive(self, name: str, default: Any = _MISSING) -> float:
        """A number > 0, and at least 1/CONSTANT_LIMIT so that its inverse is finite."""
        value = float(self.get(name, "float", default, check=_positive, why="> 0"))
        if value < 1.0 / CONSTANT_LIMIT:
            raise ScenarioError(f"scenario key '{self.key(name)}' must be at least "
                                f"{1.0 / CONSTANT_LIMIT:g}, got {show(value)}")
        return value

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
                f"unknown scenario key {show(self.key(unknown[0]))} "
                f"(known here: {sorted(self.read)})"
            )


def _convert(value: Any, kind: str, key: str) -> Any:
    def bad(expected: str) -> ScenarioError:
        return ScenarioError(f"scenario key '{key}' must be {expected}, got {show(value)}")

    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("an integer")
        return value
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("a number")
        if not math.isfinite(value):
            raise bad("a finite number")
        if abs(value) > CONSTANT_LIMIT:
            raise bad(f"of magnitude at most {CONSTANT_LIMIT:g}")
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
                if abs(v) > WORLD_LIMIT:
                    raise bad(f"numbers of magnitude at most {WORLD_LIMIT:g}")
        if len({len(r) for r in rows}) != 1:
            raise bad("rows of equal length")
        return np.asarray(arr, dtype=np.float64)
    if kind == "list":
        if not isinstance(value, list):
            raise bad("a list")
        return value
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
        sensors: The readings' noise, dropout and faults (default: exact readings).
        realtime: Real-time mode's rates and limits (:mod:`zo_field.world.timing`).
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
    sensors: SensorModel = dataclass_field(default_factory=SensorModel)
    realtime: RealtimeSettings = dataclass_field(default_factory=RealtimeSettings)

    @property
    def n(self) -> int:
        return self.formation.n

    @property
    def is_realtime_run(self) -> bool:
        """Whether this is a real-time run's derived scenario (ticks, not iterations)."""
        return self.realtime.step_time is not None

    def replace(self, **changes: Any) -> Scenario:
        """A variant with other top-level values (``name``, ``seed``, ``iterations``,
        ``dt``), validated as the file is; a new seed draws the random start anew.

        Raises:
            ScenarioError: Naming the key and value, or a key that cannot be replaced.
        """
        unknown = sorted(set(changes) - set(_HEADER))
        if unknown:
            raise ScenarioError(f"scenario key {show(unknown[0])} cannot be replaced "
                                f"(replaceable: {list(_HEADER)})")
        raw = {**self.raw, **changes}
        top = _Section(raw, "")
        name, _, seed, iterations, dt = _header(top)
        initial = self.initial
        if seed != self.seed:
            initial = _initial(top.section("initial"), self.formation, seed,
                               self.agent.potential.r_safe)
        return dataclasses.replace(self, name=name, seed=seed, iterations=iterations, dt=dt,
                                   initial=initial, raw=raw)


def _path(sec: _Section, d: int) -> fields.Path:
    kind = sec.get("kind", "str", check=lambda v: v in ("circle", "line", "waypoints"),
                   why="one of circle, line, waypoints")
    speed = sec.get("speed", "float", check=lambda v: v >= 0.0, why="≥ 0")
    path: fields.Path
    try:
        if kind == "circle":
            centre = sec.get("centre", "vector", np.zeros(d))
            path = fields.CirclePath(tuple(centre.tolist()),
                                     sec.positive("radius"),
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
                    f"scenario key '{sec.key('Q')}' must be {d}×{d}, got {show(q.tolist())}"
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
            if pos.shape[0] > MAX_AGENTS:
                raise ScenarioError(f"scenario key '{sec.key('positions')}' has {pos.shape[0]} "
                                    f"agents; at most {MAX_AGENTS} are supported")
            edges = sec.get("edges", "matrix")
            if edges.shape[1] != 2 or np.any(edges != np.round(edges)):
                raise ScenarioError(
                    f"scenario key '{sec.key('edges')}' must be pairs of agent indices, "
                    f"got {show(sec.data['edges'])}"
                )
            form = shapes.custom(pos, [(int(e[0]), int(e[1])) for e in edges])
        else:
            side = sec.positive("side", 4.0)
            rings = sec.get("rings", "int", 2, check=lambda v: 1 <= v <= 10, why="in 1..10")
            form = shapes.build(shape, side=side, rings=rings)
        sec.done()
        extent = float(np.max(np.abs(form.positions)))
        if extent > WORLD_LIMIT:
            raise ScenarioError(f"scenario key '{sec.path}' spans {extent:.3g} units; at most "
                                f"{WORLD_LIMIT:g} fit the world")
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
    """The ``algorithm:`` section: one key per row of :data:`zo_agent.core.params.PARAMETERS`;
    L defaults to the field's, L_φ to 2 λ_max of the graph Laplacian."""
    derived = {"lipschitz": field.lipschitz,
               "lipschitz_phi": laplacian_lipschitz([list(n) for n in form.neighbours])}
    values: dict[str, object] = {}
    for p in PARAMETERS:
        default = derived[p.name] if p.default is None else p.default
        value = sec.get(p.name, p.kind.__name__, default)
        why = p.problem(value)
        if why is not None:
            raise ScenarioError(f"scenario key '{sec.key(p.name)}' {why}, got "
                                f"{show(sec.data.get(p.name, value))}")
        values[p.name] = value
    sec.done()
    try:
        return AgentParams.from_values(values)
    except ValueError as exc:
        raise ScenarioError(f"scenario key '{sec.path}': {exc}") from exc


def _initial(sec: _Section, form: shapes.Formation, seed: int, r_safe: float) -> FloatArray:
    n, d = form.n, form.dimension
    kind = sec.get("kind", "str", check=lambda v: v in ("random_box", "given"),
                   why="'random_box' or 'given'")
    assign = sec.get("assign", "str", "index", check=lambda v: v in ASSIGNMENTS,
                     why=f"one of {', '.join(ASSIGNMENTS)}")
    if kind == "given":
        pos = sec.get("positions", "matrix")
        if pos.shape != (n, d):
            raise ScenarioError(
                f"scenario key '{sec.key('positions')}' must be {n}×{d} (n agents × d), "
                f"got shape {pos.shape}"
            )
        sec.done()
        return assign_slots(np.asarray(pos), form.positions, assign)
    low = sec.get("low", "vector")
    high = sec.get("high", "vector")
    sep = sec.get("min_separation", "float", 1.5 * r_safe,
                  check=lambda v: v > r_safe, why=f"> r_safe = {r_safe}")
    sec.done()
    for key, v in (("low", low), ("high", high)):
        if v.shape != (d,):
            raise ScenarioError(f"scenario key '{sec.key(key)}' must have {d} entries, "
                                f"got {show(v.tolist())}")
    if np.any(high <= low):
        raise ScenarioError(f"scenario key '{sec.key('high')}' must exceed low "
                            f"{low.tolist()} everywhere, got {show(high.tolist())}")
    return assign_slots(_place(sec.path, n, low, high, sep, seed), form.positions, assign)


#: How agents take the formation's slots: agent i the slot i (``index``), or the start
#: positions matched to the slots by least total squared distance (``nearest``).
ASSIGNMENTS = ("index", "nearest")


def assign_slots(start: FloatArray, slots: FloatArray, how: str) -> FloatArray:
    """The start positions in the order of the slots they are given.

    ``nearest`` places the shape on the start's centroid and solves the assignment of
    start positions to slots with the least total squared distance (scipy's
    ``linear_sum_assignment``, the Hungarian method), so that agents need not cross each
    other to reach their slots; agent i then starts at the position matched to slot i.
    """
    if how == "index":
        return start
    from scipy.optimize import linear_sum_assignment

    target = slots - slots.mean(axis=0) + start.mean(axis=0)
    cost = np.sum((target[:, None, :] - start[None, :, :]) ** 2, axis=2)  # slot × start
    rows, cols = linear_sum_assignment(cost)
    return np.asarray(start[cols[np.argsort(rows)]])


#: Densest packing of equal discs (d = 2) and balls (d = 3).
_PACKING_DENSITY = {2: math.pi / math.sqrt(12.0), 3: math.pi / math.sqrt(18.0)}


def _place(key: str, n: int, low: FloatArray, high: FloatArray, sep: float,
           seed: int) -> FloatArray:
    """n seeded uniform points in the box [low, high], pairwise at least ``sep`` apart.

    Draws a point at a time and keeps it if it is far enough from those kept. Refuses at
    once a box that cannot hold n points ``sep`` apart (balls of radius sep/2 centred in
    the box fill at most the densest packing of the box grown by sep/2), and gives up after
    :data:`PLACEMENT_SECONDS` or 10 000 · n draws.
    """
    d = low.shape[0]
    room = float(np.prod(high - low + sep))
    ball = math.pi ** (d / 2) / math.gamma(d / 2 + 1) * (sep / 2) ** d
    where = f"scenario key '{key}': cannot place {n} agents {sep:g} apart in the box " \
            f"{show(low.tolist())}..{show(high.tolist())}"
    if n * ball > _PACKING_DENSITY[d] * room:
        raise ScenarioError(f"{where} (they need at least {n * ball / _PACKING_DENSITY[d]:.4g} "
                            f"of the {room:.4g} available)")
    rng = np.random.default_rng(seed)
    pts = np.empty((n, d))
    m = 0
    deadline = time.monotonic() + PLACEMENT_SECONDS
    for draw in range(10000 * n):
        p = rng.uniform(low, high)
        if m == 0 or float(np.min(np.linalg.norm(pts[:m] - p, axis=1))) >= sep:
            pts[m] = p
            m += 1
            if m == n:
                return pts
        if draw % 1024 == 1023 and time.monotonic() > deadline:
            break
    raise ScenarioError(f"{where} (placed {m} in {PLACEMENT_SECONDS:g} s)")


#: The top-level values :meth:`Scenario.replace` may change.
_HEADER = ("name", "seed", "iterations", "dt")


def _header(top: _Section) -> tuple[str, int, int, int, float]:
    """Name, dimension, seed, iterations and dt of a document."""
    name = top.get("name", "str", check=lambda v: bool(_NAME_RE.match(v)),
                   why="a name of at most 100 letters, digits, '_', '-' or '.'")
    d = top.get("dimension", "int", check=lambda v: v in (2, 3), why="2 or 3")
    seed = top.get("seed", "int", 0, check=lambda v: v >= 0, why="≥ 0")
    iterations = top.get("iterations", "int", check=lambda v: v >= 1, why="≥ 1")
    dt = top.get("dt", "float", 0.1, check=lambda v: 1e-6 <= v <= 3600.0,
                 why="in [1e-06, 3600] seconds")
    if iterations * dt > MAX_STAMP_SECONDS:
        raise ScenarioError(
            f"scenario key 'iterations' = {iterations} at dt = {dt:g} s runs past the largest "
            f"ROS stamp ({MAX_STAMP_SECONDS} s)")
    return name, d, seed, iterations, dt


def parse(data: Any, *, source: str = "scenario") -> Scenario:
    """Validate a parsed YAML document and build the scenario.

    Args:
        data: The document (a mapping).
        source: Where it came from, for messages.

    Raises:
        ScenarioError: Naming the first bad key and its value.
    """
    top = _Section(data, "")
    name, d, seed, iterations, dt = _header(top)
    form = _formation(top.section("formation"), d)
    n_declared = top.get("agents", "int", form.n, check=lambda v: v >= 1, why="≥ 1")
    if n_declared != form.n:
        raise ScenarioError(
            f"scenario key 'agents' = {n_declared} but formation "
            f"'{form.name}' has {form.n} agents"
        )
    field = _field(top.section("field"), d)
    agent = _agent(top.section("algorithm", {}), field, form)
    initial = _initial(top.section("initial"), form, seed, agent.potential.r_safe)
    sensors = _sensors(top.section("sensors", {}), form.n)
    realtime = _realtime(top.section("realtime", {}), form.n)
    top.done()
    del source
    return Scenario(name, d, seed, iterations, dt, form, field, agent, initial, dict(data),
                    sensors, realtime)


def _realtime(sec: _Section, n: int) -> RealtimeSettings:
    """The optional ``realtime:`` section (:mod:`zo_field.world.timing`)."""
    def rate(s: _Section, key: str, default: float) -> float:
        return float(s.get(key, "float", default, check=lambda v: 0.0 < v <= MAX_RATE,
                           why=f"a rate in (0, {MAX_RATE:g}] Hz"))

    base = RealtimeSettings()
    sensor_rate = rate(sec, "sensor_rate", base.sensor_rate)
    physics_rate = rate(sec, "physics_rate", base.physics_rate)
    ratio = physics_rate / sensor_rate
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ScenarioError(f"scenario key '{sec.key('physics_rate')}' must be a whole "
                            f"multiple of sensor_rate = {sensor_rate:g}, got {physics_rate:g}")
    rates = []
    for j, item in enumerate(sec.get("rates", "list", [])):
        r = _Section(item, sec.key(f"rates[{j}]"))
        agent = r.get("agent", "int", check=lambda v: 0 <= v < n, why=f"an agent in 0..{n - 1}")
        rates.append((agent, rate(r, "rate", base.rate)))
        r.done()
    step_time = sec.get("step_time", "float", None, check=lambda v: 1e-6 <= v <= 3600.0,
                        why="in [1e-06, 3600] seconds")
    out = RealtimeSettings(
        rate=rate(sec, "rate", base.rate), rates=tuple(rates),
        jitter=float(sec.get("jitter", "float", base.jitter, check=lambda v: 0.0 <= v <= 0.5,
                             why="in [0, 0.5]")),
        staleness=sec.positive("staleness", base.staleness),
        sensor_rate=sensor_rate, physics_rate=physics_rate,
        command_timeout=sec.positive("command_timeout", base.command_timeout),
        input_delay=float(sec.get("input_delay", "float", 0.0,
                                  check=lambda v: 0.0 <= v <= 10.0, why="in [0, 10] s")),
        input_loss=float(sec.get("input_loss", "float", 0.0,
                                 check=lambda v: 0.0 <= v < 1.0, why="in [0, 1)")),
        step_time=step_time)
    sec.done()
    return out


def _sensors(sec: _Section, n: int) -> SensorModel:
    """The optional ``sensors:`` section: ``noise`` (σ ≥ 0), ``dropout`` (in [0, 1)) and
    ``faults``, a list of ``{agent, kind: nan|stuck, from, to}`` (iterations from ≤ k < to).
    """
    noise = sec.get("noise", "float", 0.0, check=lambda v: v >= 0.0, why="≥ 0")
    dropout = sec.get("dropout", "float", 0.0, check=lambda v: 0.0 <= v < 1.0,
                      why="in [0, 1)")
    raw = sec.get("faults", "list", [])
    faults = []
    for j, item in enumerate(raw):
        f = _Section(item, sec.key(f"faults[{j}]"))
        agent = f.get("agent", "int", check=lambda v: 0 <= v < n, why=f"an agent in 0..{n - 1}")
        kind = f.get("kind", "str", check=lambda v: v in FAULT_KINDS,
                     why=f"one of {', '.join(FAULT_KINDS)}")
        start = f.get("from", "int", check=lambda v: v >= 0, why="≥ 0")
        stop = f.get("to", "int", check=functools.partial(operator.lt, start),
                     why=f"> from = {start}")
        f.done()
        faults.append(SensorFault(agent, kind, start, stop))
    sec.done()
    return SensorModel(noise, dropout, tuple(faults))


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, reading ``1e-3`` and ``1e200`` as numbers (YAML 1.2).

    PyYAML follows YAML 1.1, whose float pattern needs a dot and a signed exponent, so
    ``1e-3`` would be the string '1e-3'."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                |[-+]?\.(?:inf|Inf|INF)
                |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def read_document(path: str | FsPath) -> Any:
    """The YAML document of a scenario file, not yet validated.

    Raises:
        ScenarioError: One line naming the file and what is wrong with it: missing,
            unreadable, too large, binary, not UTF-8, or not YAML.
    """
    p = FsPath(path)
    where = f"scenario file {show(str(p))}"
    try:
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ScenarioError(f"{where} is {size} bytes; a scenario has at most "
                                f"{MAX_FILE_BYTES}")
        raw = p.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"cannot read {where}: {exc.strerror}") from exc
    nul = raw.find(b"\0")
    if nul >= 0:
        raise ScenarioError(f"{where} is binary (a NUL byte at offset {nul}), not YAML text")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{where} is not UTF-8 text (byte 0x{raw[exc.start]:02x} at "
                            f"offset {exc.start})") from exc
    try:
        return yaml.load(text, Loader=_Loader)  # a SafeLoader
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ScenarioError(f"{where} is not valid YAML{at}: {exc.problem}") from exc
    except (yaml.YAMLError, RecursionError, ValueError) as exc:
        raise ScenarioError(f"{where} is not valid YAML: {show(str(exc))}") from exc


def apply_overrides(doc: Any, settings: list[str]) -> Any:
    """A copy of ``doc`` with ``KEY=VALUE`` settings applied (``--set``): KEY a dotted
    scenario key (``algorithm.c``, ``field.path.speed``), VALUE read as YAML (``50``,
    ``1e-3``, ``[1, 2]``, ``lattice``). The result is validated like a file, by :func:`parse`.

    Raises:
        ScenarioError: For a setting without ``=`` or a key that crosses a non-mapping.
    """
    out = copy.deepcopy(doc)
    for setting in settings:
        key, sep, text = setting.partition("=")
        if not sep or not key or any(not part for part in key.split(".")):
            raise ScenarioError(f"--set expects KEY=VALUE with a dotted scenario key, got "
                                f"{show(setting)}")
        try:
            value = yaml.load(text, Loader=_Loader)  # a SafeLoader
        except yaml.YAMLError as exc:
            raise ScenarioError(f"--set {show(setting)}: the value is not YAML ({exc})") from exc
        node = out
        *parents, last = key.split(".")
        for i, part in enumerate(parents):
            if not isinstance(node, dict):
                break
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ScenarioError(f"--set {show(setting)}: scenario key "
                                    f"'{'.'.join(parents[:i + 1])}' is not a mapping")
        if not isinstance(node, dict):
            raise ScenarioError(f"--set {show(setting)}: a scenario document must be a mapping")
        node[last] = value
    return out


def load(path: str | FsPath) -> Scenario:
    """Read and validate a scenario file.

    Raises:
        ScenarioError: If the file is missing, not YAML, or invalid.
    """
    return parse(read_document(path), source=str(path))


def memory_bytes(n: int, d: int, iterations: int) -> int:
    """Memory a run of n agents over ``iterations`` needs for its per-iteration arrays:
    the simulator (and a report reading a bag back) holds about 6 arrays of d numbers and
    24 of one per agent and iteration (positions, commands, Λ, ∇φ, λ, α, φ, δ, …)."""
    return 8 * n * (iterations + 1) * (6 * d + 24)


#: Bag bytes per agent and iteration, measured on the default scenario (24.1 MB for 7
#: agents × 3000 iterations is 1150), with room for the markers and diagnostics.
BAG_BYTES_PER_AGENT_ITERATION = 1400


def _gib(b: float) -> str:
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if b >= size:
            return f"{b / size:.3g} {unit}"
    return f"{b / 1024:.3g} KiB"


def available_memory() -> int:
    """MemAvailable of /proc/meminfo in bytes (physical pages × page size elsewhere)."""
    try:
        for line in FsPath("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))


def check_resources(sc: Scenario, iterations: int | None = None, *,
                    bag_dir: FsPath | None = None) -> None:
    """Refuse a run this machine cannot hold, before anything runs.

    Args:
        sc: The scenario.
        iterations: The iteration count actually run (default the scenario's).
        bag_dir: Where a bag will be written; its file system must have room for it.

    Raises:
        ScenarioError: Naming 'iterations', the need and what is available.
    """
    k = sc.iterations if iterations is None else iterations
    need = memory_bytes(sc.n, sc.dimension, k)
    have = available_memory()
    if need > 0.8 * have:
        raise ScenarioError(
            f"scenario key 'iterations' = {k} with {sc.n} agents needs about {_gib(need)} of "
            f"memory; this machine has {_gib(have)} available")
    if bag_dir is not None:
        probe = FsPath(bag_dir).resolve()
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        bag = BAG_BYTES_PER_AGENT_ITERATION * sc.n * (k + 1)
        free = shutil.disk_usage(probe).free
        if bag > free:
            raise ScenarioError(
                f"scenario key 'iterations' = {k} with {sc.n} agents records about {_gib(bag)}; "
                f"{probe} has {_gib(free)} free")


def builtin(name: str = "default") -> FsPath:
    """Path of a scenario shipped with the package (``src/zo_field/world/scenarios``)."""
    ref = resources.files("zo_field.world") / "scenarios" / f"{name}.yaml"
    return FsPath(str(ref))


def packaged() -> list[str]:
    """The names of the scenarios shipped with the package."""
    folder = resources.files("zo_field.world") / "scenarios"
    return sorted(FsPath(str(f)).stem for f in folder.iterdir() if str(f).endswith(".yaml"))


def locate(arg: str | None) -> FsPath:
    """A scenario argument: a file, or the name of a packaged scenario (``lattice``);
    none: the packaged ``default``. A missing file is left to :func:`read_document` to
    name, unless the argument is a packaged name."""
    if not arg:
        return builtin("default")
    path = FsPath(arg)
    if not path.exists() and "/" not in arg and arg in packaged():
        return builtin(arg)
    return path
