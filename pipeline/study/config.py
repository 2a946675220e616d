"""Sweep configuration: the one place where user input is validated.

A sweep is described by a YAML file (see ``configs/``) plus optional dotted-key
overrides from the command line. :func:`load_config` turns both into a frozen
:class:`SweepConfig` of typed, range-checked values; everything downstream trusts it
and checks nothing again. Every problem is a :class:`ConfigError` whose message is one
line naming the file, the dotted key and what would have been allowed::

    configs/lm.yaml: grid.mu.start: must be > 0 for a log scale, got 0.0; allowed: a finite number > 0

The model is chosen in a top-level ``model:`` section (``name``: ziegler | chain,
``variant``: cubic | exact, ``n_links``; all optional, defaults ziegler, cubic and the
model's own number of links); the legacy ``solver.model: cubic | exact`` is still read
as the variant. Grid axes and fixed values (``parameters:``, ``initial:``) may be any
parameter or initial coordinate of that model; their names, defaults and ranges come
from the model's metadata (``pipeline.models``), nothing is hard-coded here.

Linked initial axes: ``initial.along: {direction, velocity}`` with a ``grid.amplitude``
axis (or ``initial.along.amplitude``, one value) sets q(0) = amplitude x direction,
the direction normalised to max_i |d_i| = 1 (so amplitude = max_i |q_i(0)|, rad): a
stated list of N components, ``critical_mode`` (the linearisation's mode at the
stability boundary lam_cr of the point's other parameters) or ``least_damped_mode``
(each point's own); with ``velocity: mode`` also v(0) = amplitude x Re(s phi)
(``pipeline.analysis.modes``). The q_i_0 (v_i_0) it sets are then neither axes nor
fixed values (``Along``, ``along_names``; ``pipeline.study.grid`` computes them).

Grid coordinates are stored as written: the interior points of a ``{start, stop,
num}`` axis are rounded to 15 significant digits (the endpoints are kept exactly), so
``linspace(0, 2.5, 51)`` holds 0.15, not 0.15000000000000002, and
``frame[frame.mu == 0.15]`` selects its row. The change is below 1e-15 relative.

Units: times in s, angles in rad, the model parameters as in ``shared/model.md``.
Numbers are YAML 1.2 ints and floats (a plain ``1e-3`` is a float; a quoted ``'50'``
is text, refused where a number is due), never booleans (only ``true`` / ``false``
are: YAML 1.2's core schema, ``TRUE_FALSE``; ``yes`` / ``off`` are text), and must be
finite and in range (an integer beyond the float range says so): model parameters
as their ParameterSpec says (|value| <= 1e6), |q_i(0)| <= pi rad and inside the
escape radius, |v_i(0)| <= 1e6 rad/s, times <= 1e12 s. A file is bounded while it
is parsed, before anything is built from it (MAX_YAML_BYTES, MAX_YAML_NODES with
aliases expanded, MAX_YAML_DEPTH). An error message never formats a whole value.
The step budget of the runs (solver.max_steps) needs the eigenvalues of the grid and
is checked by ``pipeline.study.budget.check_step_budget``. Nothing is written.
"""

from __future__ import annotations

import difflib
import hashlib
import importlib
import json
import math
import numbers
import os
import re
import reprlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from pipeline.classification.classify import Thresholds
from pipeline.models import DEFAULT_MODEL, REGISTRY, VARIANTS, Model, get_model, register_model
from pipeline.models.spec import PARAMETER_LIMIT, bounds_in_words


def axis_names(model: Model) -> tuple[str, ...]:
    """Every name that can be a grid axis or a fixed value of ``model``: its
    parameters, then its initial values (q1_0..qN_0, v1_0..vN_0)."""
    return model.parameter_names + model.initial_names


#: The axis names of the default model (ziegler: lam mu c kappa beta gamma q1_0 q2_0 v1_0 v2_0).
AXIS_NAMES: tuple[str, ...] = axis_names(get_model(DEFAULT_MODEL))
#: Largest grid accepted (points); the result table of a bigger one would not fit in memory.
MAX_POINTS = 20_000_000
#: Significant digits the interior points of a range axis are rounded to (see the docstring).
AXIS_DIGITS = 15


@dataclass(frozen=True)
class Range:
    """Allowed values of a number: finite, and within ``lower`` / ``upper`` (None:
    unbounded on that side), each bound inclusive or not. Same wording as
    ``ParameterSpec.allowed`` so the CLI and the config say the same."""

    lower: float | None = None
    lower_inclusive: bool = True
    upper: float | None = None
    upper_inclusive: bool = True

    def describe(self) -> str:
        return bounds_in_words(self.lower, self.lower_inclusive, self.upper, self.upper_inclusive, "a finite number")

    def violation(self, number: float) -> str | None:
        """What is wrong with the finite ``number`` ("must be >= 0, got -1.0"), or None."""
        if self.lower is not None and (number < self.lower or (number == self.lower and not self.lower_inclusive)):
            return f"must be {'>=' if self.lower_inclusive else '>'} {self.lower:g}, got {number!r}"
        if self.upper is not None and (number > self.upper or (number == self.upper and not self.upper_inclusive)):
            return f"must be {'<=' if self.upper_inclusive else '<'} {self.upper:g}, got {number!r}"
        return None


_POSITIVE = Range(0.0, False)
#: Largest solver.escape_radius (rad): angles of a million radians (160,000 turns) are a
#: runaway by any measure, and the numba kernels' sines are defined only below
#: ``lane_trig.DOMAIN`` (4.2e8 rad), where they turn NaN (an escape of their own).
MAX_ESCAPE_RADIUS = 1e6
#: Largest |initial angle| (rad): beyond pi the same configuration comes around again
#: (and it must lie inside solver.escape_radius too, or the run escapes at once).
INITIAL_ANGLE_LIMIT = math.pi
#: Largest |initial rate| (rad/s): the parameters' own bound (spec.PARAMETER_LIMIT),
#: a thousand times the fastest joint rate sqrt(c) the parameters allow.
INITIAL_RATE_LIMIT = PARAMETER_LIMIT
#: Largest t_end and t_max (s): finite with room (4 x t_end must not overflow); the
#: step budget (solver.max_steps) is what really bounds a run.
MAX_TIME = 1e12

#: The grid axis of ``initial.along``: q(0) = amplitude x direction (rad, max_i |q_i(0)|).
AMPLITUDE_AXIS = "amplitude"
#: Keys of ``initial.along``; the named directions (``pipeline.analysis.modes``) and the
#: velocity choices: "mode" (v(0) = amplitude Re(s phi), only for a named mode) or
#: "initial" (v_i_0 from ``initial``/their defaults, 0).
ALONG_KEYS: tuple[str, ...] = ("direction", "velocity", "amplitude")
MODE_DIRECTIONS: tuple[str, ...] = ("critical_mode", "least_damped_mode")
VELOCITIES: tuple[str, ...] = ("mode", "initial")
#: Most distinct non-load parameter points whose critical mode is checked at load time
#: (each is a critical-load search, ~300 small eigenproblems); more are refused at load
#: (the sweep would otherwise meet a point without a boundary after work began).
MAX_CRITICAL_CHECKS = 4096

#: Top-level keys of a sweep file, in the order ``to_dict`` writes them.
TOP_KEYS: tuple[str, ...] = (
    "study",
    "description",
    "model",
    "grid",
    "parameters",
    "initial",
    "solver",
    "classifier",
    "run",
    "refine",
    "basins",
    "output",
)
#: Keys of one grid axis: the range form {start, stop, num[, scale]} or the list form {values}.
RANGE_KEYS: tuple[str, ...] = ("start", "stop", "num", "scale")
AXIS_KEYS: tuple[str, ...] = RANGE_KEYS + ("values",)
AXIS_FORMS = "{start, stop, num} with optional scale (linear|log), or {values: [...]}"
#: Axis scales: numpy.linspace, numpy.geomspace, or an explicit list.
SCALES: tuple[str, ...] = ("linear", "log", "values")

#: Keys of the ``model`` section.
MODEL_KEYS: tuple[str, ...] = ("name", "variant", "n_links", "module")
DEFAULT_VARIANT = "cubic"
ENGINES: tuple[str, ...] = ("auto", "numpy", "numba")
BACKENDS: tuple[str, ...] = ("loky", "threads", "sequential", "dask")
#: Defaults of ``solver``; t_max defaults to T_MAX_FACTOR * t_end, dt "auto" means None.
SOLVER_DEFAULTS: dict[str, Any] = {
    "engine": "auto",
    "t_end": 400.0,
    "t_max": None,
    "dt": "auto",
    # rad: a bar (or, cubic, the mass matrix long before) turned right over; no
    # bounded cycle of these columns comes near it (issue 13: at 2.5 rad the label
    # followed the radius, not the dynamics).
    "escape_radius": 2 * math.pi,
    "max_steps": 2_000_000,
    # When set: undecided runs go on past t_max up to this many e-folding times of
    # their linear growth or decay (within max_steps): simulate.run_length_limit.
    "growth_times": None,
    # Shoot for the periodic orbit of damped cycles and undecided runs (certified
    # limit cycles). Costly for many links (numpy shooting): a study may switch it off.
    "certify": True,
}
#: Keys of ``solver``: its settings, and the legacy ``model`` (the variant, now ``model.variant``).
SOLVER_KEYS: tuple[str, ...] = ("model", *SOLVER_DEFAULTS)
T_MAX_FACTOR = 4.0
#: Bounds on a run's steps. An explicit dt leaves at least MIN_STEPS_PER_RUN steps
#: per t_end (a run must be resolved, and the envelope needs its windows), and every
#: run (explicit or automatic dt, checked by ``pipeline.study.budget``) needs at most
#: solver.max_steps up to t_max. The default, 2,000,000, is about 5 times what the
#: default study's longest run takes (406,267 steps, extended past t_max by
#: solver.growth_times; t_max alone is 3200 s at dt ~ 0.1 s, 32,000 steps; the stiffest
#: shipped study, beta_lambda, needs 345,000). It bounds one run of the numba kernel
#: at about 0.3 s for the two-bar column (6.6e6 steps/s for a lone trajectory,
#: 5e7-2e8 trajectory-steps/s per core in a batch) and about 20 s for a 20-link
#: chain (1e5 steps/s), measured on the shared 2-core machine. Raising it is an
#: explicit choice, up to MAX_STEPS_LIMIT.
MIN_STEPS_PER_RUN = 100
MAX_STEPS_LIMIT = 1_000_000_000
RUN_DEFAULTS: dict[str, Any] = {"chunk_size": 1024, "n_jobs": 1, "backend": "loky", "scheduler": None}
REFINE_DEFAULTS: dict[str, Any] = {"levels": 0}


def refine_level_limit(shape: Sequence[int]) -> int:
    """Most ``refine.levels`` that change anything on a grid of ``shape`` (points per
    axis): the first lattice takes every 2^K-th point, so once 2^K >= num - 1 of the
    longer axis it is the grid's corners alone and further levels only repeat it
    (at least 1, so that any grid of 2+ points per axis may be refined)."""
    longest = max((int(n) for n in shape), default=2)
    return max(1, (max(longest - 1, 1) - 1).bit_length())  # ceil(log2(num - 1))


#: Most refine.levels of any grid: the longest axis within MAX_POINTS beside a second
#: axis of 2 points has MAX_POINTS / 2 points, 2^24 >= 1e7 - 1 (see refine_level_limit).
MAX_REFINE_LEVELS = refine_level_limit((MAX_POINTS // 2, 2))
#: Scheduler address schemes a dask client connects through (distributed.comm's
#: backends but inproc, which lives in one process only).
SCHEDULER_SCHEMES: tuple[str, ...] = ("tcp", "tls", "ws", "wss", "ucx")
#: 'SCHEME://HOST:PORT' (SCHEME optional, tcp) as distributed.comm.addressing parses
#: it: a host name or IPv4 address, or an IPv6 address in brackets, and a port number.
_SCHEDULER_PATTERN = re.compile(
    rf"(?:(?P<scheme>{'|'.join(SCHEDULER_SCHEMES)})://)?"
    r"(?P<host>[A-Za-z0-9](?:[A-Za-z0-9._-]*[A-Za-z0-9])?|\[[0-9A-Fa-f:.]+\]):(?P<port>[0-9]{1,5})"
)
_STUDY_PATTERN = re.compile(r"[A-Za-z0-9_.-]+")
_DEFAULT_STUDY = "sweep"  # for configs built from a dict without a study name


class ConfigError(ValueError):
    """Invalid sweep configuration.

    ``str(err)`` is one line, ``"<file>: <key.path>: <what is wrong>; allowed: <what is
    allowed>"``; the four parts are also attributes.
    """

    def __init__(
        self, source: str, key: str, problem: str, allowed: str, override: str | None = None, shown: str = ""
    ) -> None:
        self.source, self.key, self.problem, self.allowed = source, key, problem, allowed
        #: The dotted key of the override (``load_config(path, overrides)``) the problem
        #: came from (``shown``: its value, short), None when it is the file's: the
        #: command line names its --set or flag instead of the file.
        self.override, self.shown = override, shown
        said = problem if override is None else f"{problem} (from override {override}={shown})"
        super().__init__(" ".join(f"{source}: {key}: {said}; allowed: {allowed}".splitlines()))

    def __reduce__(self) -> tuple[type, tuple[str, str, str, str, str | None, str]]:
        return type(self), (self.source, self.key, self.problem, self.allowed, self.override, self.shown)


class _Problem(Exception):
    """A ConfigError before the source is known (raised by the validators below)."""

    def __init__(self, key: str, problem: str, allowed: str) -> None:
        super().__init__(key, problem, allowed)
        self.key, self.problem, self.allowed = key, problem, allowed


class FixedValues(Mapping[str, float]):
    """Read-only name -> value mapping that is hashable and picklable (a
    ``types.MappingProxyType`` is neither, and configs travel to worker processes)."""

    __slots__ = ("_data",)

    def __init__(self, data: Mapping[str, float] | None = None) -> None:
        self._data = dict(data or {})

    def __getitem__(self, name: str) -> float:
        return self._data[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __hash__(self) -> int:
        return hash(tuple(self._data.items()))

    def __repr__(self) -> str:
        return f"FixedValues({self._data!r})"


@dataclass(frozen=True)
class Axis:
    """One grid axis: ``name`` (an axis name of the model), its resolved finite ``values`` (at
    least one) and how they were made, ``scale`` "linear" | "log" | "values"."""

    name: str
    values: tuple[float, ...]
    scale: str

    @property
    def num(self) -> int:
        return len(self.values)

    def spec(self) -> dict[str, Any]:
        """The axis as a file would give it; range axes also carry their resolved values."""
        if self.scale == "values":
            return {"values": list(self.values)}
        return {
            "start": self.values[0],
            "stop": self.values[-1],
            "num": self.num,
            "scale": self.scale,
            "values": list(self.values),
        }


@dataclass(frozen=True)
class ModelChoice:
    """Which model a study runs: ``name`` (a key of ``pipeline.models.REGISTRY``:
    "ziegler" or "chain"), ``variant`` ("cubic": the third-order truncation, the
    paper's eq. 13 for ziegler; "exact"), ``n_links`` (None: the model's default,
    filled in on construction) and ``module``: the importable module that states a
    model of one's own (docs/adding_a_model.md), registered when the choice is
    resolved, in this process or a worker's. Hashable and picklable; ``resolve()``
    gives the Model."""

    name: str = DEFAULT_MODEL
    variant: str = DEFAULT_VARIANT
    n_links: int | None = None
    module: str | None = None

    def __post_init__(self) -> None:
        if self.module is not None:
            register_model(importlib.import_module(self.module))
        if self.n_links is None and self.name in REGISTRY:
            object.__setattr__(self, "n_links", REGISTRY[self.name].default_n_links)

    def resolve(self) -> Model:
        """The Model (``pipeline.models.get_model``; cached per process)."""
        if self.module is not None and self.name not in REGISTRY:
            register_model(importlib.import_module(self.module))
        return get_model(self.name, self.variant, self.n_links)

    def to_dict(self) -> dict[str, Any]:
        section: dict[str, Any] = {"name": self.name, "variant": self.variant, "n_links": self.n_links}
        if self.module is not None:
            section["module"] = self.module
        return section


@dataclass(frozen=True)
class SolverConfig:
    """Integration settings (the model is chosen in ``SweepConfig.model``).

    engine         "auto", "numpy" or "numba"
    t_end          s, > 0: every run is integrated this long
    t_max          s, >= t_end: undecided runs are extended up to here
    dt             s, > 0, or None for an automatic step
    escape_radius  rad, > 0 and <= MAX_ESCAPE_RADIUS: leaving it is divergent flutter
    max_steps      the most steps any run may need up to t_max (integer, MIN_STEPS_PER_RUN
                   to MAX_STEPS_LIMIT); ``pipeline.study.budget`` refuses grids beyond it,
                   and it bounds the extension of undecided runs past t_max
    certify        true/false: shoot for the periodic orbit of limit cycles, undetermined
                   and slowly decaying damped runs (``pipeline.analysis.periodic``)
    growth_times   None (off) or > 0: runs still undecided at t_max go on up to this many
                   e-folding times 1 / |Re s| of their linearisation (within max_steps)
    """

    engine: str = SOLVER_DEFAULTS["engine"]
    t_end: float = SOLVER_DEFAULTS["t_end"]
    t_max: float = T_MAX_FACTOR * SOLVER_DEFAULTS["t_end"]
    dt: float | None = None
    escape_radius: float = SOLVER_DEFAULTS["escape_radius"]
    max_steps: int = SOLVER_DEFAULTS["max_steps"]
    growth_times: float | None = SOLVER_DEFAULTS["growth_times"]
    certify: bool = SOLVER_DEFAULTS["certify"]


@dataclass(frozen=True)
class RunConfig:
    """Execution settings (they never change the numbers).

    chunk_size  trajectories per batch, >= 1
    n_jobs      worker count >= 1, or -1 for all cores
    backend     "loky" (worker processes), "threads" (worker threads in this process:
                no start-up, for the numba engine, which releases the GIL),
                "sequential" or "dask"
    scheduler   dask scheduler address such as "tcp://127.0.0.1:8786"; None with dask
                starts a local cluster
    """

    chunk_size: int = RUN_DEFAULTS["chunk_size"]
    n_jobs: int = RUN_DEFAULTS["n_jobs"]
    backend: str = RUN_DEFAULTS["backend"]
    scheduler: str | None = None


@dataclass(frozen=True)
class RefineConfig:
    """Adaptive refinement: ``levels`` >= 0 (0: none); > 0 needs a 2-axis grid."""

    levels: int = REFINE_DEFAULTS["levels"]


@dataclass(frozen=True)
class Along:
    """Initial states along a direction (``initial.along``): q(0) = a d, with a the
    ``amplitude`` grid axis (or the fixed ``amplitude``, rad) and d the direction
    normalised to max_i |d_i| = 1, so that a = max_i |q_i(0)|.

    direction  "critical_mode": the least-damped mode of the linearisation at the
               stability boundary lam_cr of each point's other parameters;
               "least_damped_mode": that of each grid point itself; or the tuple of
               N stated components (q1..qN; normalised here, sign kept)
    velocity   "mode": v(0) = a Re(s phi) from the mode's eigenvalue s (the modal
               solution at the instant its largest coordinate peaks; see
               ``pipeline.analysis.modes``); "initial": v_i_0 from ``initial``
    amplitude  rad, the one amplitude when there is no ``grid.amplitude`` axis, else None
    """

    direction: str | tuple[float, ...]
    velocity: str
    amplitude: float | None = None

    @property
    def is_mode(self) -> bool:
        return isinstance(self.direction, str)

    def to_dict(self) -> dict[str, Any]:
        section: dict[str, Any] = {
            "direction": self.direction if self.is_mode else list(self.direction),
            "velocity": self.velocity,
        }
        if self.amplitude is not None:
            section["amplitude"] = self.amplitude
        return section


@dataclass(frozen=True)
class SweepConfig:
    """A validated sweep: the model, grid axes, fixed values and every setting, resolved.

    ``fixed`` maps every axis name of the model (``axis_names(model.resolve())``) that
    is not an axis to its value, except the initial values ``along`` sets (q1_0..qN_0,
    and v1_0..vN_0 with velocity "mode"): those follow from the ``amplitude`` axis
    (``grid.grid_values``). ``source`` is the YAML file it came from (None when built
    from a dict).
    """

    source: Path | None
    study: str
    description: str
    model: ModelChoice
    axes: tuple[Axis, ...]
    fixed: Mapping[str, float]
    solver: SolverConfig
    classifier: Thresholds
    run: RunConfig
    refine: RefineConfig
    output: Path
    basins: Any = None  # pipeline.study.basins.BasinsConfig of a basins study (issue 12), else None
    along: Along | None = None  # initial states along a direction (initial.along), else None
    # The input mapping (after overrides) as JSON, so with_overrides re-derives defaults.
    _raw: str = field(default="", repr=False, compare=False)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(axis.num for axis in self.axes)

    @property
    def n_points(self) -> int:
        return math.prod(self.shape)

    def to_dict(self) -> dict[str, Any]:
        """The resolved configuration as plain data; loading it gives the same config."""
        solver = asdict(self.solver)
        solver["dt"] = "auto" if self.solver.dt is None else self.solver.dt
        model = self.model.resolve()
        return {
            "study": self.study,
            "description": self.description,
            "model": self.model.to_dict(),
            "grid": {axis.name: axis.spec() for axis in self.axes},
            "parameters": {name: self.fixed[name] for name in model.parameter_names if name in self.fixed},
            "initial": {
                **({"along": self.along.to_dict()} if self.along is not None else {}),
                **{name: self.fixed[name] for name in model.initial_names if name in self.fixed},
            },
            "solver": solver,
            "classifier": asdict(self.classifier),
            "run": asdict(self.run),
            "refine": asdict(self.refine),
            **({"basins": self.basins.to_dict()} if self.basins is not None else {}),
            "output": str(self.output),
        }

    def to_yaml(self) -> str:
        return dump_yaml(self.to_dict())

    def fingerprint(self) -> str:
        """SHA-256 (hex) of what determines the numbers: the model, axes, fixed values,
        solver, classifier and refinement; not run settings, output, description or
        source. (The model's generated code enters the sweep's cache key separately.)"""
        resolved = self.to_dict()
        payload = {
            "model": resolved["model"],
            "axes": [{"name": a.name, "scale": a.scale, "values": list(a.values)} for a in self.axes],
            "fixed": dict(self.fixed),
            **{key: resolved[key] for key in ("solver", "classifier", "refine")},
            **({"along": self.along.to_dict()} if self.along is not None else {}),
        }
        canonical = json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(canonical.encode()).hexdigest()

    def with_overrides(self, overrides: Mapping[str, object]) -> SweepConfig:
        """A new config with dotted-key ``overrides`` applied to the original input,
        validated exactly like :func:`load_config` (defaults such as t_max re-derived)."""
        if self._raw:
            saved = json.loads(self._raw)
            label, raw = saved["label"], saved["data"]
        else:
            label, raw = (str(self.source) if self.source else "<dict>"), self.to_dict()
        return _build(raw, label, self.source, overrides)


def load_config(path: str | os.PathLike, overrides: Mapping[str, object] | None = None) -> SweepConfig:
    """Read and validate the sweep file at ``path``, with dotted-key ``overrides``
    (e.g. ``{"solver.t_end": 100}``; a None value means "not given")."""
    path = Path(path)
    label = str(path)
    try:
        content = _read_at_most(path, MAX_YAML_BYTES + 1)
        if len(content) > MAX_YAML_BYTES:
            raise ConfigError(label, "<file>", f"larger than {MAX_YAML_BYTES // 2**20} MiB", YAML_LIMITS)
        text = content.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc)
        raise ConfigError(label, "<file>", f"cannot read it: {reason}", "a readable UTF-8 YAML file") from None
    try:
        data = yaml.load(text, Loader=_StrictLoader)  # noqa: S506 (a SafeLoader subclass)
    except YAMLTooLarge as exc:
        where = _where(exc.problem_mark)
        raise ConfigError(label, where, f"refused before building it: {exc.problem}", YAML_LIMITS) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(label, _where(mark), f"invalid YAML: {_cut(problem)}", "YAML mapping syntax") from None
    return _build(data, label, path, overrides)


def check_no_basins(config: SweepConfig, source: str | None = None) -> None:
    """A sweep (``pipeline sweep``, ``pipeline.sweep``) refuses a config with a
    ``basins:`` section, which only ``pipeline basins`` reads: the sweep would run the
    grid from its fixed initial values and silently ignore the section."""
    if config.basins is not None:
        where = source or (str(config.source) if config.source is not None else "<dict>")
        raise ConfigError(
            where,
            "basins",
            "a basins: section belongs to `pipeline basins` configs; a sweep would ignore it",
            f"a sweep file without basins: (run this one with `pipeline basins {where}`)",
        )


def load_yaml(text: str) -> object:
    """``text`` parsed like a sweep file: safe, no duplicate keys, refused (YAMLTooLarge,
    a yaml.YAMLError) beyond the MAX_YAML_* bounds before it is expanded. For YAML
    given elsewhere, such as the values of ``--set key=value``."""
    if len(text) > MAX_YAML_BYTES:
        raise YAMLTooLarge(f"larger than {MAX_YAML_BYTES // 2**20} MiB", None)
    return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 (a SafeLoader subclass)


def _read_at_most(path: Path, limit: int, block: int = 2**16) -> bytes:
    """Up to ``limit`` bytes of ``path`` in blocks (``read(limit)`` would allocate
    ``limit`` bytes up front; a FIFO or /dev/zero never ends)."""
    parts: list[bytes] = []
    size = 0
    with path.open("rb") as handle:
        while size < limit:
            part = handle.read(min(block, limit - size))
            if not part:
                break
            parts.append(part)
            size += len(part)
    return b"".join(parts)


def _where(mark: yaml.Mark | None) -> str:
    return f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "<file>"


def config_from_dict(
    data: Mapping, source: str = "<dict>", overrides: Mapping[str, object] | None = None
) -> SweepConfig:
    """Validate an already-parsed sweep mapping; ``source`` only names it in messages
    (and gives the default study name when it looks like a file name)."""
    return _build(data, source, None, overrides)


# --- building -------------------------------------------------------------------------


def _build(data: object, label: str, path: Path | None, overrides: Mapping[str, object] | None) -> SweepConfig:
    applied: dict[str, object] = {}
    try:
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise _Problem("<top level>", f"must be a mapping, got {_show(data)}", "a mapping with a 'grid' key")
        raw, applied = _merge_overrides(data, overrides)
        config = _parse(raw, label, path)
    except _Problem as p:
        override = next((key for key in applied if p.key == key or p.key.startswith((key + ".", key + "["))), None)
        shown = "" if override is None else _show(applied[override])
        raise ConfigError(label, p.key, p.problem, p.allowed, override, shown) from None
    saved = json.dumps({"label": label, "data": raw}, default=_plain)
    return replace(config, _raw=saved)


def _merge_overrides(data: Mapping, overrides: Mapping[str, object] | None) -> tuple[dict[str, Any], dict[str, object]]:
    """Copy ``data`` with each dotted override set in it; returns (merged, applied)."""
    merged = dict(data)
    applied: dict[str, object] = {}
    if overrides is None:
        return merged, applied
    if not isinstance(overrides, Mapping):
        raise _Problem("<overrides>", f"must be a mapping, got {_show(overrides)}", "dotted keys to values")
    for dotted, value in overrides.items():
        if value is None:  # "not given", e.g. an unset command-line option
            continue
        parts = dotted.split(".") if isinstance(dotted, str) else [""]
        if not all(parts):
            raise _Problem("<overrides>", f"bad override key {_show(dotted)}", "dotted keys such as 'solver.t_end'")
        node = merged
        for depth, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = {}
            elif not isinstance(child, Mapping):
                where = ".".join(parts[: depth + 1])
                raise _Problem(where, f"must be a mapping to take override {_show(dotted)}", "a mapping")
            node[part] = node = dict(child)
        node[parts[-1]] = value
        applied[dotted] = value
    # The variant has two spellings (model.variant and the legacy solver.model): an
    # override of either replaces whatever the file gave in the other one.
    for given, other in (("model.variant", "solver.model"), ("solver.model", "model.variant")):
        if given in applied and other not in applied:
            section, key = other.split(".")
            if isinstance(merged.get(section), Mapping) and key in merged[section]:
                merged[section] = {k: v for k, v in merged[section].items() if k != key}
    return merged, applied


#: Top-level keys of the other commands' files -> the command that reads them (said
#: when such a file is given to a sweep).
OTHER_FILES: dict[str, str] = {
    "curve": "pipeline pfluger figures --config FILE",
    "sign_map": "pipeline pfluger figures --config FILE",
    "umbrella": "pipeline pfluger figures --config FILE",
    "undamped": "pipeline verify herrmann-jong --config FILE",
    "damped": "pipeline verify herrmann-jong --config FILE",
}


def _other_file(key: str) -> str:
    """' (this is a file of `command`)' when ``key`` belongs to another command's file."""
    command = OTHER_FILES.get(key)
    return f" (this looks like a file of `{command}`, not a sweep)" if command else ""


#: What each top-level key of a sweep file takes (said when one is given as null).
TOP_ALLOWED: dict[str, str] = {
    "study": "a study name (letters, digits and _ . -)",
    "description": "any text",
    "model": f"a mapping with keys {', '.join(MODEL_KEYS)}",
    "parameters": "a mapping of parameter names to numbers",
    "initial": "a mapping of initial values (q1_0, v1_0, ...) or along to numbers",
    "solver": f"a mapping with keys {', '.join(SOLVER_KEYS)}",
    "classifier": "a mapping of classifier thresholds",
    "run": f"a mapping with keys {', '.join(RUN_DEFAULTS)}",
    "refine": f"a mapping with keys {', '.join(REFINE_DEFAULTS)}",
    "basins": "a mapping with samples, seed and box (a `pipeline basins` file)",
    "output": "a non-empty path string ending in .parquet",
}


def _no_null_keys(raw: Mapping[str, Any]) -> None:
    """A top-level key given as null (``output:`` with nothing after it, ``grid: ~``)
    is refused: it would silently mean the default (``output: null`` wrote
    results/<file stem>.parquet relative to the working directory)."""
    for key in TOP_KEYS:
        if key in raw and raw[key] is None and key != "grid":  # grid: null is "no grid axes given"
            raise _Problem(key, "is null (empty)", f"{TOP_ALLOWED[key]}; leave {key} out for its default")


def _read_as(value: object, key: str) -> str:
    """Why the text of ``key`` came out as no text: what YAML read it as, and to quote it."""
    import datetime

    kinds = ((bool, "true/false"), ((int, float), "a number"), ((datetime.date, datetime.datetime), "a date"))
    for types, words in kinds:
        if isinstance(value, types):
            return f" (YAML read it as {words}: quote it, e.g. {key}: '{value}')"
    return ""


def _parse(raw: Mapping[str, Any], label: str, path: Path | None) -> SweepConfig:
    _known_keys("", raw, TOP_KEYS, _other_file)
    _no_null_keys(raw)
    solver_raw = _section(raw, "solver", SOLVER_KEYS)
    choice = _model_choice(_section(raw, "model", MODEL_KEYS), solver_raw)
    model = choice.resolve()
    from pipeline.study.store import column_clashes  # the results' schema (store imports this module lazily)

    clashes = column_clashes(model)
    if clashes:
        raise _Problem(
            "model", f"model {model.key} names a parameter or initial value {clashes[0]!r}, a column of the results "
            "table it would silently replace",
            "parameter names other than the results table's columns (README: Reading the results in pandas)",
        )  # fmt: skip
    names = axis_names(model)
    hint = _other_model_hint(model)
    grid_names = names if AMPLITUDE_AXIS in names else (*names, AMPLITUDE_AXIS)
    grid = _section(raw, "grid", grid_names, "axis names", hint)
    if not grid:
        raise _Problem("grid", "no grid axes given", f"a mapping of axis names ({', '.join(names)}) to specs")
    fixed = {**model.defaults, **model.initial_defaults}
    initial = _section(raw, "initial", (*model.initial_names, "along"), "names", hint)
    along_raw = initial.pop("along", None)
    for section, given in (
        ("parameters", _section(raw, "parameters", model.parameter_names, "names", hint)),
        ("initial", initial),
    ):
        for name, value in given.items():
            if name in grid:
                raise _Problem(
                    f"{section}.{name}",
                    f"{name} is also a grid axis (grid.{name})",
                    "each name either in grid or fixed, not both",
                )
            fixed[name] = _number(f"{section}.{name}", value, _bound(model, name))
    axes = _axes(grid, model)
    solver = _solver(solver_raw)
    along = _along(along_raw, grid, initial, axes, fixed, model, solver.escape_radius)
    if along is not None and raw.get("basins") is not None:
        raise _Problem(
            "initial.along",
            "cannot be combined with a basins section (basins samples the initial states itself)",
            "initial.along in a sweep, or basins with initial values, not both",
        )
    derived = set(along_names(model, along))
    _check_initial_inside(axes, fixed, model, solver.escape_radius, derived)
    classifier = _thresholds(_section(raw, "classifier", tuple(f.name for f in fields(Thresholds))))
    run = _run(_section(raw, "run", tuple(RUN_DEFAULTS)))
    refine = _refine(_section(raw, "refine", tuple(REFINE_DEFAULTS)), axes)

    stem = path.stem if path is not None else None
    study = raw.get("study")
    if study is None:
        from_label = Path(label).stem
        study = stem or (from_label if _STUDY_PATTERN.fullmatch(from_label) else _DEFAULT_STUDY)
    if not isinstance(study, str) or not _STUDY_PATTERN.fullmatch(study):
        origin = "" if raw.get("study") is not None else " (from the file name; give study: explicitly)"
        quote = _read_as(study, "study")
        raise _Problem(
            "study", f"bad study name {_show(study)}{origin}{quote}", "letters, digits and _ . - (at least one)"
        )
    description = raw.get("description", "")
    if not isinstance(description, str):
        quote = _read_as(description, "description")
        raise _Problem("description", f"must be a string, got {_show(description)}{quote}", "any text")
    output = raw.get("output")
    if output is None:
        output = Path("results") / f"{stem or study}.parquet"
    elif isinstance(output, (str, os.PathLike)) and os.fspath(output):
        output = Path(output)
    else:
        raise _Problem("output", f"must be a file path, got {_show(output)}", "a non-empty path string")

    basins = None
    if raw.get("basins") is not None:  # issue 12: pipeline.study.basins validates its own section
        from pipeline.study.basins import BasinsConfig  # here: basins imports this module

        basins = BasinsConfig.from_mapping(raw["basins"], label, model)
    return SweepConfig(
        source=path,
        study=study,
        description=description,
        model=choice,
        axes=axes,
        fixed=FixedValues({name: fixed[name] for name in names if name not in grid and name not in derived}),
        solver=solver,
        classifier=classifier,
        run=run,
        refine=refine,
        output=output,
        basins=basins,
        along=along,
    )


def along_names(model: Model, along: Along | None) -> tuple[str, ...]:
    """The initial values of ``model`` that ``along`` sets: q1_0..qN_0, and v1_0..vN_0
    with velocity "mode" (none without ``along``)."""
    if along is None:
        return ()
    dof = model.n_dof
    return model.initial_names[: 2 * dof] if along.velocity == "mode" else model.initial_names[:dof]


_ALONG_FORMS = (
    "{direction: critical_mode | least_damped_mode | [d1, ..., dN], velocity: mode | initial} "
    "with a grid.amplitude axis (or a fixed amplitude in rad)"
)


def _along(
    given: object,
    grid: Mapping[str, Any],
    initial: Mapping[str, Any],
    axes: tuple[Axis, ...],
    fixed: Mapping[str, float],
    model: Model,
    radius: float,
) -> Along | None:
    """The ``initial.along`` section, checked against the grid and the other initial
    values (see ``Along``); None when it is absent (then ``grid.amplitude`` is refused)."""
    axis = next((a for a in axes if a.name == AMPLITUDE_AXIS), None)
    if given is None:
        if axis is not None and AMPLITUDE_AXIS not in axis_names(model):
            raise _Problem(
                f"grid.{AMPLITUDE_AXIS}",
                "an amplitude axis needs a direction (initial.along)",
                f"grid.{AMPLITUDE_AXIS} together with initial.along: {_ALONG_FORMS}",
            )
        return None
    key = "initial.along"
    if not isinstance(given, Mapping):
        raise _Problem(key, f"must be a mapping, got {_show(given)}", _ALONG_FORMS)
    _known_keys(key, given, ALONG_KEYS)
    dof, coordinates = model.n_dof, ", ".join(model.coordinate_names)
    direction_allowed = f"{', '.join(MODE_DIRECTIONS)}, or a list of {dof} numbers ({coordinates}), not all zero"
    if "direction" not in given:
        raise _Problem(key, "missing direction", direction_allowed)
    raw_direction = given["direction"]
    direction: str | tuple[float, ...]
    if isinstance(raw_direction, str):
        direction = _choice(f"{key}.direction", raw_direction, MODE_DIRECTIONS)
        if direction == "critical_mode" and "lam" not in model.parameter_names:
            raise _Problem(f"{key}.direction", f"model {model.name} has no load lam, so no critical load",
                           f"least_damped_mode, or a list of {dof} numbers")  # fmt: skip
    else:
        if not isinstance(raw_direction, (list, tuple)) or len(raw_direction) != dof:
            size = len(raw_direction) if isinstance(raw_direction, (list, tuple)) else 0
            count = f"{size} component{'s' * (size != 1)}" if isinstance(raw_direction, (list, tuple)) else None
            got = count or _show(raw_direction)
            raise _Problem(
                f"{key}.direction",
                f"got {got}, model {model.name} has {dof} coordinates ({coordinates})",
                direction_allowed,
            )
        direction = tuple(
            _number(f"{key}.direction[{i}]", v, None, direction_allowed) for i, v in enumerate(raw_direction)
        )
        if not any(direction):
            raise _Problem(f"{key}.direction", "is all zero (no direction)", direction_allowed)
        from pipeline.analysis.modes import stated_direction

        direction = tuple(float(v) for v in stated_direction(direction))
    is_mode = isinstance(direction, str)
    velocity = given.get("velocity", "mode" if is_mode else "initial")
    velocity = _choice(f"{key}.velocity", velocity, VELOCITIES)
    if velocity == "mode" and not is_mode:
        raise _Problem(
            f"{key}.velocity",
            "'mode' needs a mode's eigenvalue; a stated direction has none",
            "initial (v_i_0 from the initial section, default 0) for a stated direction; mode or initial for "
            + " / ".join(MODE_DIRECTIONS),
        )
    amplitude_allowed = (f"a number of rad from 0 to min(pi, solver.escape_radius) = "
                         f"{min(INITIAL_ANGLE_LIMIT, radius):g}")  # fmt: skip
    amplitude = None
    if "amplitude" in given:
        if axis is not None:
            raise _Problem(
                f"{key}.amplitude",
                f"given both here and as grid.{AMPLITUDE_AXIS}",
                f"one amplitude: grid.{AMPLITUDE_AXIS} (an axis) or {key}.amplitude (one value)",
            )
        amplitude = _number(
            f"{key}.amplitude", given["amplitude"], Range(0.0, True, INITIAL_ANGLE_LIMIT), amplitude_allowed
        )
    elif axis is None:
        raise _Problem(key, "no amplitude: give a grid.amplitude axis or initial.along.amplitude", _ALONG_FORMS)
    largest = max(axis.values) if axis is not None else amplitude
    if largest is not None and largest > radius:
        where = f"grid.{AMPLITUDE_AXIS}" if axis is not None else f"{key}.amplitude"
        raise _Problem(where, f"{largest:g} rad starts outside solver.escape_radius {radius:g} rad "
                       "(the run would escape at once)", amplitude_allowed)  # fmt: skip
    along = Along(direction, velocity, amplitude)
    for name in along_names(model, along):
        for section, mapping in (("grid", grid), ("initial", initial)):
            if name in mapping:
                what = (
                    "q(0) = amplitude x direction"
                    if name.startswith("q")
                    else "v(0) = amplitude x Re(s phi), velocity: mode"
                )
                raise _Problem(
                    f"{section}.{name}",
                    f"{name} is also set by initial.along ({what}); given both ways",
                    f"either initial.along or {name}, not both"
                    + ("; with velocity: initial, v_i_0 may be given" if name.startswith("v") else ""),
                )
    if direction == "critical_mode":
        _check_critical_modes(axes, fixed, model)
    return along


def _check_critical_modes(axes: tuple[Axis, ...], fixed: Mapping[str, float], model: Model) -> None:
    """Every distinct point of the parameters other than lam has a stability boundary
    (when there are at most MAX_CRITICAL_CHECKS of them)."""
    others = [n for n in model.parameter_names if n != "lam"]
    values = {a.name: np.asarray(a.values, dtype=np.float64) for a in axes if a.name in others}
    distinct = math.prod(v.size for v in values.values())
    if distinct > MAX_CRITICAL_CHECKS:  # each is a search; the sweep would find a missing one too late
        raise _Problem(
            "initial.along.direction",
            f"critical_mode needs a critical-load search per point of the parameters other than lam: "
            f"{distinct} here, at most {MAX_CRITICAL_CHECKS}",
            f"fewer such points, least_damped_mode, or a list of {model.n_dof} numbers",
        )
    mesh = np.meshgrid(*values.values(), indexing="ij") if values else []
    points = {n: m.ravel() for n, m in zip(values, mesh, strict=True)}
    size = next(iter(points.values())).size if points else 1
    arrays = {n: points[n] if n in points else np.full(size, float(fixed[n])) for n in others}
    from pipeline.analysis.linear import critical_load, default_lam_max

    lam_cr, _ = critical_load(model, **arrays)
    missing = np.flatnonzero(~np.isfinite(lam_cr))
    if missing.size:
        at = ", ".join(f"{n} = {arrays[n][missing[0]]:g}" for n in values) or "the fixed parameters"
        raise _Problem(
            "initial.along.direction",
            f"critical_mode: q = 0 has no stability boundary for lam in (0, {default_lam_max(model):g}] "
            f"at {at} ({missing.size} of {lam_cr.size} parameter points)",
            f"least_damped_mode, or a list of {model.n_dof} numbers",
        )


def _model_choice(given: Mapping[str, Any], solver: Mapping[str, Any]) -> ModelChoice:
    """The ``model`` section, with the legacy ``solver.model`` as the variant; a
    ``module`` is imported and registered first (its model's name is then allowed)."""
    module = given.get("module")
    if module is not None:
        if not isinstance(module, str) or not re.fullmatch(r"[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*", module):
            raise _Problem("model.module", f"not a module name: {_show(module)}", "a dotted Python module name")
        try:
            register_model(importlib.import_module(module))
        except Exception as error:  # any failure of a user's module is a config error
            reason = " ".join(f"{type(error).__name__}: {error}".split())[:200]
            raise _Problem(
                "model.module", f"cannot register {_show(module)} ({reason})",
                "an importable module stating a model (docs/adding_a_model.md), on PYTHONPATH",
            ) from None  # fmt: skip
    name = given.get("name")
    name = DEFAULT_MODEL if name is None else _choice("model.name", name, tuple(REGISTRY))
    variant = given.get("variant")
    if variant is not None:
        variant = _choice("model.variant", variant, VARIANTS)
    legacy = solver.get("model")
    if legacy is not None:
        legacy = _choice("solver.model", legacy, VARIANTS)
        if variant is not None and legacy != variant:
            raise _Problem(
                "solver.model",
                f"{legacy!r} conflicts with model.variant {variant!r}",
                "one variant: model.variant (solver.model is its legacy spelling), or both the same",
            )
        variant = legacy
    definition = REGISTRY[name]
    low, high = definition.n_links_range
    n_links = given.get("n_links")
    if n_links is None:
        n_links = definition.default_n_links
    else:
        if low == high:
            allowed = f"{low} (model {name} has a fixed number of links)"
        else:
            allowed = f"an integer from {low} to {high} (model {name})"
        n_links = _integer("model.n_links", n_links, low, allowed)
        if n_links > high:
            raise _Problem("model.n_links", f"must be <= {high}, got {n_links}", allowed)
    return ModelChoice(name, variant or DEFAULT_VARIANT, n_links, module)


def _bound(model: Model, name: str) -> Range:
    """The allowed values of an axis name of ``model``: a parameter's ParameterSpec
    range; |q_i(0)| <= INITIAL_ANGLE_LIMIT, |v_i(0)| <= INITIAL_RATE_LIMIT."""
    if name == AMPLITUDE_AXIS and name not in axis_names(model):  # initial.along's max_i |q_i(0)|
        return Range(0.0, True, INITIAL_ANGLE_LIMIT, True)
    if name not in model.parameter_names:
        limit = INITIAL_ANGLE_LIMIT if name.startswith("q") else INITIAL_RATE_LIMIT
        return Range(-limit, True, limit, True)
    spec = model.spec(name)
    return Range(spec.lower, bool(spec.lower_inclusive), spec.upper, bool(spec.upper_inclusive))


_INITIAL_PATTERN = re.compile(r"[qv](\d+)_0")


def _other_model_hint(model: Model) -> Callable[[str], str]:
    """A function naming where an unknown axis name belongs, if anywhere: a parameter
    of another registered model, or an initial value of a longer chain."""

    def hint(key: str) -> str:
        match = _INITIAL_PATTERN.fullmatch(key)
        if match and int(match[1]) > model.n_links:
            high = model.definition.n_links_range[1]
            links = [name for name, d in REGISTRY.items() if d.n_links_range[1] >= int(match[1])]
            if high >= int(match[1]):
                remedy = "set model.n_links"
            elif links:
                remedy = f"model {' or '.join(links)} takes more"
            else:
                remedy = f"no model has {match[1]} links"
            return f" (model {model.name} has {model.n_links} link{'s' * (model.n_links != 1)}; {remedy})"
        owners = [name for name, d in REGISTRY.items() if name != model.name and key in {p.name for p in d.parameters}]
        if owners:
            return f" (a parameter of model {', '.join(owners)}, not of {model.name}; set model.name)"
        return ""

    return hint


def _axes(grid: Mapping[str, Any], model: Model) -> tuple[Axis, ...]:
    """All axes; sizes are checked against MAX_POINTS before any range is materialised."""
    plans = [_axis_plan(name, spec, _bound(model, name)) for name, spec in grid.items()]
    sizes = [num for num, _ in plans]
    total = math.prod(sizes)
    if total > MAX_POINTS:
        breakdown = " x ".join(f"{name} {num}" for name, num in zip(grid, sizes, strict=True))
        raise _Problem(
            "grid",
            f"{total} points ({breakdown}) is too large for memory",
            f"at most {MAX_POINTS} points",
        )
    return tuple(make() for _, make in plans)


def _axis_plan(name: str, spec: object, bound: Range) -> tuple[int, Callable[[], Axis]]:
    """Validate one axis spec (``bound``: the allowed range of its values); returns
    its length and a function that builds it."""
    key = f"grid.{name}"
    if not isinstance(spec, Mapping):
        raise _Problem(key, f"must be a mapping, got {_show(spec)}", AXIS_FORMS)
    _known_keys(key, spec, AXIS_KEYS)
    if "values" in spec and not set(spec) & {"start", "stop", "num"}:
        if "scale" in spec:
            raise _Problem(key, "'values' cannot be combined with 'scale'", AXIS_FORMS)
        values = _number_list(f"{key}.values", spec["values"], bound)
        _distinct(f"{key}.values", values)
        return len(values), lambda: Axis(name, values, "values")
    missing = [k for k in ("start", "stop", "num") if k not in spec]
    if missing:
        raise _Problem(key, f"missing {', '.join(missing)}", AXIS_FORMS)
    scale = _choice(f"{key}.scale", spec.get("scale", "linear"), ("linear", "log"))
    if scale == "log":  # positive, and within the quantity's own upper bound
        bound = replace(bound, lower=0.0, lower_inclusive=False)
    start = _number(f"{key}.start", spec["start"], bound)
    stop = _number(f"{key}.stop", spec["stop"], bound)
    num = _integer(f"{key}.num", spec["num"], 1, "an integer >= 1")
    if num > MAX_POINTS:  # refuse before allocating
        return num, lambda: Axis(name, (), scale)

    def make() -> Axis:
        values = _resolve(key, scale, start, stop, num)
        if "values" in spec:  # the resolved copy written by to_dict: must agree
            given = _number_list(f"{key}.values", spec["values"], None)
            if len(given) != num or not np.allclose(given, values, rtol=1e-12, atol=0.0):
                raise _Problem(
                    f"{key}.values",
                    "does not match the grid of start, stop, num",
                    f"{AXIS_FORMS}; values beside start/stop/num only as their resolved grid",
                )
        return Axis(name, values, scale)

    return num, make


def _resolve(key: str, scale: str, start: float, stop: float, num: int) -> tuple[float, ...]:
    """numpy.linspace or numpy.geomspace, checked finite and kept within the endpoints;
    the endpoints exactly as given, the interior rounded to AXIS_DIGITS significant
    digits (so that a decimal step gives the decimals a user would type)."""
    with np.errstate(all="ignore"):
        grid = np.linspace(start, stop, num) if scale == "linear" else np.geomspace(start, stop, num)
    if not np.all(np.isfinite(grid)):
        raise _Problem(key, f"the {scale} grid from {start!r} to {stop!r} overflows", "a finite span")
    values = [float(f"{v:.{AXIS_DIGITS}g}") for v in grid.tolist()]
    values[0], values[-1] = start, (stop if num > 1 else start)
    grid = np.clip(values, min(start, stop), max(start, stop))  # guard against rounding past them
    resolved = tuple(float(v) for v in grid)
    _distinct(key, resolved, f"start != stop, or num 1 (a {scale} grid of distinct values)")
    return resolved


def _distinct(key: str, values: Sequence[float], allowed: str = "each value once") -> None:
    """An axis lists each value once (0.0 and -0.0 are one value): a repeated value
    would run one point twice and repeat a coordinate of the exported Dataset."""
    seen: dict[float, int] = {}
    for index, value in enumerate(values):
        if value in seen:
            raise _Problem(
                key, f"{value!r} repeats (entries {seen[value]} and {index}; 0.0 and -0.0 are one value)", allowed
            )
        seen[value] = index


def _solver(given: Mapping[str, Any]) -> SolverConfig:
    s = {**SOLVER_DEFAULTS, **{k: v for k, v in given.items() if k not in ("dt", "max_steps") or v is not None}}
    t_end = _number("solver.t_end", s["t_end"], Range(0.0, False, MAX_TIME))
    if s["t_max"] is None:
        t_max = T_MAX_FACTOR * t_end
    else:
        t_max = _number("solver.t_max", s["t_max"], Range(t_end, True, MAX_TIME),
                        f"a finite number >= t_end ({t_end:g}) and <= {MAX_TIME:g}")  # fmt: skip
    max_steps = _whole(
        "solver.max_steps", s["max_steps"], MIN_STEPS_PER_RUN, MAX_STEPS_LIMIT,
        f"an integer from {MIN_STEPS_PER_RUN} to {MAX_STEPS_LIMIT:,} (default {SOLVER_DEFAULTS['max_steps']:,})",
    )  # fmt: skip
    dt = s["dt"]
    if not (isinstance(dt, str) and dt.strip() == "auto"):
        dt = _number("solver.dt", dt, _POSITIVE, "'auto' or a finite number > 0")
        low, high = t_max / max_steps, t_end / MIN_STEPS_PER_RUN
        allowed = (f"'auto', or a step from t_max / solver.max_steps = {low:.3g} s "
                   f"to t_end / {MIN_STEPS_PER_RUN} = {high:.3g} s")  # fmt: skip
        if dt > high:
            raise _Problem("solver.dt", f"{dt:g} s leaves fewer than {MIN_STEPS_PER_RUN} steps in t_end", allowed)
        if dt < low:
            steps = t_max / dt
            raise _Problem(
                "solver.dt", f"{dt:g} s needs {steps:.3g} steps up to t_max > solver.max_steps {max_steps:,}", allowed
            )
    return SolverConfig(
        engine=_choice("solver.engine", s["engine"], ENGINES),
        t_end=t_end,
        t_max=t_max,
        dt=None if isinstance(dt, str) else dt,
        escape_radius=_number("solver.escape_radius", s["escape_radius"], Range(0.0, False, MAX_ESCAPE_RADIUS)),
        max_steps=max_steps,
        growth_times=None
        if s["growth_times"] is None
        else _number("solver.growth_times", s["growth_times"], _POSITIVE, "null (off) or a finite number > 0"),
        certify=_flag("solver.certify", s["certify"]),
    )


def _check_initial_inside(
    axes: tuple[Axis, ...], fixed: Mapping[str, float], model: Model, radius: float, derived: set[str] | None = None
) -> None:
    """Every initial angle must start inside the escape radius (max_i |q_i| <= radius
    is what a run must stay in; one that starts outside counts as escaped at once).
    The ``derived`` ones (set by initial.along) are checked through the amplitude."""
    for name in model.initial_names[: model.n_dof]:
        if derived and name in derived:
            continue
        axis = next((a for a in axes if a.name == name), None)
        values = axis.values if axis is not None else (fixed[name],)
        worst = max(values, key=abs)
        if abs(worst) > radius:
            key = f"grid.{name}" if axis is not None else f"initial.{name}"
            raise _Problem(
                key,
                f"{worst:g} rad starts outside solver.escape_radius {radius:g} rad (the run would escape at once)",
                f"|{name}| <= solver.escape_radius ({radius:g} rad), or a larger escape_radius",
            )


def _thresholds(given: Mapping[str, Any]) -> Thresholds:
    """Thresholds from the given fields; their ranges are Thresholds' own checks."""
    values: dict[str, float | int] = {}
    for f in fields(Thresholds):
        if f.name in given:
            key = f"classifier.{f.name}"
            if isinstance(f.default, int):
                values[f.name] = _integer(key, given[f.name], 1, "an integer >= 1")
            else:
                values[f.name] = _number(key, given[f.name], None)
    try:
        return Thresholds(**values)
    except ValueError as exc:
        message = str(exc)
        name = next((f.name for f in fields(Thresholds) if f.name in message), None)
        rule = re.search(r"must (.+?), got", message)
        allowed = f"a number that must {rule[1]}" if rule else "see pipeline.classification.classify.Thresholds"
        raise _Problem(f"classifier.{name}" if name else "classifier", message, allowed) from None


def _run(given: Mapping[str, Any]) -> RunConfig:
    r = {**RUN_DEFAULTS, **given}
    backend = _choice("run.backend", r["backend"], BACKENDS)
    scheduler = r["scheduler"]
    if scheduler is not None:
        if not isinstance(scheduler, str) or not scheduler.strip():
            raise _Problem("run.scheduler", f"must be an address string, got {_show(scheduler)}", SCHEDULER_ALLOWED)
        if backend != "dask":
            raise _Problem("run.scheduler", f"given with backend {backend!r}", SCHEDULER_ALLOWED)
        scheduler = _scheduler_address(scheduler)
    n_jobs = _integer("run.n_jobs", r["n_jobs"], 1, "an integer >= 1, or -1 for all cores", also=(-1,))
    return RunConfig(
        chunk_size=_integer("run.chunk_size", r["chunk_size"], 1, "an integer >= 1"),
        n_jobs=n_jobs,
        backend=backend,
        scheduler=scheduler,
    )


#: What run.scheduler may be (see _SCHEDULER_PATTERN).
SCHEDULER_ALLOWED = (
    f"a dask scheduler address SCHEME://HOST:PORT such as 'tcp://127.0.0.1:8786' "
    f"(SCHEME {', '.join(SCHEDULER_SCHEMES)}, default tcp; PORT 1 to 65535), only with backend dask"
)


def _scheduler_address(text: str) -> str:
    """``text`` stripped if it is an address a dask client can parse (checked here, so
    that a typo is refused before any work, and without importing distributed)."""
    address = text.strip()
    match = _SCHEDULER_PATTERN.fullmatch(address)
    if match is None:
        raise _Problem("run.scheduler", f"not a scheduler address: {_show(text)}", SCHEDULER_ALLOWED)
    if not 1 <= int(match["port"]) <= 65535:
        raise _Problem("run.scheduler", f"port {int(match['port'])} out of range in {_show(text)}", SCHEDULER_ALLOWED)
    return address


def _refine(given: Mapping[str, Any], axes: tuple[Axis, ...]) -> RefineConfig:
    allowed = f"0, or an integer from 1 to {MAX_REFINE_LEVELS} with exactly 2 grid axes of at least 2 points each"
    levels = _integer("refine.levels", given.get("levels", REFINE_DEFAULTS["levels"]), 0, allowed)
    if levels > 0:
        if len(axes) != 2:
            names = ", ".join(axis.name for axis in axes)
            raise _Problem(
                "refine.levels", f"refinement needs 2 grid axes, the grid has {len(axes)} ({names})", allowed
            )
        for axis in axes:
            if axis.num < 2:
                raise _Problem("refine.levels", f"refinement needs 2+ points per axis, grid.{axis.name} has 1", allowed)
        # Levels past what this grid can use (refine_level_limit) only repeat its corner
        # lattice: accepted (results files of earlier versions store such configs) and
        # clamped where the lattice is made (refine.refined_frame); past the limit of
        # any grid, refused (2^levels would overflow an index).
        if levels > MAX_REFINE_LEVELS:
            raise _Problem("refine.levels", f"{_show(levels)} is more than any grid can use", allowed)
    return RefineConfig(levels=levels)


# --- validators: each returns a clean value or raises _Problem -------------------------


def _range(bound: Range | tuple[float, bool] | None) -> Range:
    """A Range from a Range, a (lower, inclusive) pair or None (any finite number)."""
    if bound is None:
        return Range()
    return bound if isinstance(bound, Range) else Range(float(bound[0]), bool(bound[1]))


def _describe(bound: Range | tuple[float, bool] | None) -> str:
    return _range(bound).describe()


#: The largest finite float (an integer beyond it is out of the float range).
FLOAT_MAX = float(np.finfo(np.float64).max)


def _number(key: str, value: object, bound: Range | tuple[float, bool] | None, allowed: str | None = None) -> float:
    """A finite float from an int or float within ``bound`` (a Range, or (lower,
    inclusive)). A string is refused, numeric or not: ``num: '50'`` is quoted text
    (the loader reads a plain ``1e6`` as a number, ``DECIMAL_FLOAT``)."""
    bound = _range(bound)
    allowed = allowed or bound.describe()
    if isinstance(value, str):  # a quoted '50' is text: refused, never read as a number
        raise _Problem(key, f"must be a number, not a string: got {_show(value)}", f"a number, not a string; {allowed}")
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise _Problem(key, f"must be a number, got {_show(value)}", allowed)
    try:
        number = float(value)
    except (ValueError, TypeError):  # a Real that refuses float() (a signalling Decimal NaN)
        raise _Problem(key, f"must be a number, got {_show(value)}", allowed) from None
    except OverflowError:  # an int beyond the float range
        raise _Problem(
            key, f"is too large, beyond the float range (|x| <= {FLOAT_MAX:.4g}): got {_show(value)}", allowed
        ) from None
    if not math.isfinite(number):
        raise _Problem(key, f"must be finite, got {_show(value)}", allowed)
    problem = bound.violation(number)
    if problem is not None:
        raise _Problem(key, problem, allowed)
    return number


def _number_list(key: str, value: object, bound: Range | tuple[float, bool] | None) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or not value:
        raise _Problem(
            key,
            f"must be a non-empty list, got {_show(value)}",
            f"{{values: [...]}}, each {_describe(bound)}",
        )
    return tuple(_number(f"{key}[{i}]", v, bound) for i, v in enumerate(value))


def _integer(key: str, value: object, minimum: int, allowed: str, also: tuple[int, ...] = ()) -> int:
    """An int >= ``minimum`` (or one of ``also``); floats, strings and booleans are refused."""
    if isinstance(value, str):  # a quoted '50'
        raise _Problem(
            key, f"must be an integer, not a string: got {_show(value)}", f"an integer, not a string; {allowed}"
        )
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise _Problem(key, f"must be an integer, got {_show(value)}", allowed)
    number = int(value)
    if number < minimum and number not in also:
        raise _Problem(key, f"must be >= {minimum}, got {number}", allowed)
    return number


def _whole(key: str, value: object, minimum: int, maximum: int, allowed: str) -> int:
    """A whole number from minimum to maximum, given as an int or as a float of
    integral value (a plain ``2e6`` is a float, ``DECIMAL_FLOAT``)."""
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        number = int(value)
    else:
        real = _number(key, value, None, allowed)
        if not real.is_integer():
            raise _Problem(key, f"must be a whole number, got {_show(value)}", allowed)
        number = int(real)
    if not minimum <= number <= maximum:
        raise _Problem(key, f"must be from {minimum:,} to {maximum:,}, got {number:,}", allowed)
    return number


def _flag(key: str, value: object) -> bool:
    if not isinstance(value, bool):
        raise _Problem(key, f"must be true or false, got {_show(value)}", "true or false")
    return value


def _choice(key: str, value: object, options: tuple[str, ...]) -> str:
    if isinstance(value, str) and value in options:
        return value
    raise _Problem(key, f"unknown value {_show(value)}{_did_you_mean(value, options)}", ", ".join(options))


def _section(
    raw: Mapping[str, Any],
    name: str,
    allowed: tuple[str, ...],
    what: str = "keys",
    hint: Callable[[str], str] | None = None,
) -> dict[str, Any]:
    """The mapping under top-level ``name`` ({} when absent or empty), keys checked."""
    value = raw.get(name)
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise _Problem(name, f"must be a mapping, got {_show(value)}", f"a mapping with {what} {', '.join(allowed)}")
    _known_keys(name, value, allowed, hint)
    return dict(value)


def _known_keys(
    path: str, mapping: Mapping, allowed: tuple[str, ...], hint: Callable[[str], str] | None = None
) -> None:
    for key in mapping:
        if key not in allowed:
            name = _cut(key) if isinstance(key, str) else _show(key)
            where = f"{path}.{name}" if path else name
            extra = hint(key) if hint is not None and isinstance(key, str) else ""
            raise _Problem(where, f"unknown key {_show(key)}{extra or _did_you_mean(key, allowed)}", ", ".join(allowed))


def _did_you_mean(word: object, options: tuple[str, ...]) -> str:
    if not isinstance(word, str) or len(word) > 100:  # difflib is quadratic in the length
        return ""
    match = difflib.get_close_matches(word, options, n=1)
    return f" (did you mean '{match[0]}'?)" if match else ""


#: reprlib limits for ``_show``: a value in a message is cut to a few elements per
#: level and a few levels, never formatted whole (a 1e9-node alias bomb once was).
_SHORT = reprlib.Repr()
_SHORT.maxlevel, _SHORT.maxstring, _SHORT.maxother, _SHORT.maxlong = 3, 60, 60, 40
_SHORT.maxlist = _SHORT.maxtuple = _SHORT.maxdict = _SHORT.maxset = _SHORT.maxfrozenset = 4


def _cut(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _show(value: object, limit: int = 60) -> str:
    """A short one-line representation of ``value`` (at most ``limit`` characters),
    built from a bounded amount of it (``reprlib``), whatever its size."""
    text = "null" if value is None else _SHORT.repr(value)
    return _cut(" ".join(text.split()), limit)


def _plain(value: object) -> object:
    """JSON fallback for the validated input: numpy/fraction numbers and paths."""
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, Mapping):
        return dict(value)
    raise TypeError(f"cannot store {type(value).__name__} in a config")


#: Bounds on a sweep file, checked while it is parsed, before anything is built from
#: it: its size in bytes, its nodes (scalars, lists, mappings) counted with every
#: alias expanded (an alias bomb of nine levels of ten aliases is 381 bytes and 1e9
#: nodes), and its nesting depth (PyYAML composes recursively: 250 levels overflowed
#: the interpreter stack). A real config has a few hundred nodes and depth 4; a list
#: axis of up to about MAX_YAML_NODES values fits, longer axes use {start, stop, num}.
MAX_YAML_BYTES = 16 * 2**20
MAX_YAML_NODES = 100_000
MAX_YAML_DEPTH = 32
YAML_LIMITS = (
    f"a YAML file of at most {MAX_YAML_BYTES // 2**20} MiB, {MAX_YAML_NODES:,} nodes with aliases expanded "
    f"and {MAX_YAML_DEPTH} levels of nesting"
)


class YAMLTooLarge(yaml.YAMLError):
    """A document beyond the MAX_YAML_* bounds; ``problem`` says which, ``problem_mark`` where."""

    def __init__(self, problem: str, mark: yaml.Mark | None) -> None:
        super().__init__(problem)
        self.problem, self.problem_mark = problem, mark


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate keys (plain PyYAML silently keeps the last)
    and documents beyond the MAX_YAML_* bounds, while composing them: the count of a
    node includes its aliased subtrees, so a bomb is refused after composing a few
    hundred real nodes, without ever being expanded; a recursive alias is refused too."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._level = 0
        self._expanded: dict[int, tuple[int, int]] = {}  # id(node) -> (nodes, depth), aliases expanded
        self._composed = 0

    def compose_node(self, parent: yaml.Node | None, index: object) -> yaml.Node:
        mark = self.peek_event().start_mark
        alias = self.check_event(yaml.AliasEvent)
        self._level += 1
        if self._level > MAX_YAML_DEPTH:
            raise YAMLTooLarge(f"nested deeper than {MAX_YAML_DEPTH} levels", mark)
        try:
            node = super().compose_node(parent, index)
        finally:
            self._level -= 1
        if alias:
            size = self._expanded.get(id(node))
            if size is None:  # the anchor's node is still being composed
                raise YAMLTooLarge("a recursive alias (a node that contains itself)", mark)
        else:
            self._composed += 1
            size = self._measure(node)
            self._expanded[id(node)] = size
        nodes, depth = size
        if self._level + depth > MAX_YAML_DEPTH:
            raise YAMLTooLarge(f"nested deeper than {MAX_YAML_DEPTH} levels (with aliases expanded)", mark)
        if nodes > MAX_YAML_NODES or self._composed > MAX_YAML_NODES:
            raise YAMLTooLarge(f"more than {MAX_YAML_NODES:,} nodes with aliases expanded (an alias bomb?)", mark)
        return node

    def _measure(self, node: yaml.Node) -> tuple[int, int]:
        """(nodes, depth) of a just-composed node from its children's, aliases expanded."""
        if isinstance(node, yaml.SequenceNode):
            children = node.value
        elif isinstance(node, yaml.MappingNode):
            children = [child for pair in node.value for child in pair]
        else:
            return 1, 1
        sizes = [self._expanded[id(child)] for child in children]
        return 1 + sum(n for n, _ in sizes), 1 + max((d for _, d in sizes), default=0)


def _construct_mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen: set = set()
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":
            continue
        key = loader.construct_object(key_node, deep=deep)
        try:
            duplicate = key in seen
        except TypeError:  # unhashable; construct_mapping reports it
            continue
        if duplicate:
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping",
                node.start_mark,
                f"found duplicate key {_show(key)}",
                key_node.start_mark,
            )
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)

#: Numbers as YAML 1.2 writes them, not PyYAML's YAML 1.1: a plain ``1e6`` is a float
#: (1.1 floats need a dot: it was a string), and 1.1's other integer and float forms are
#: not numbers (``017`` was octal 15, ``1:20`` base-60 80, ``0x10`` 16, ``0b11`` 3,
#: ``1_000`` 1000: silently other values) but strings, which a number refuses. Integers:
#: decimal digits (``017`` is 17, as YAML 1.2 reads it); floats: digits with a dot
#: and/or an exponent, and .inf / .nan (refused where a finite value is due).
DECIMAL_INT = re.compile(r"^[-+]?[0-9]+$")
DECIMAL_FLOAT = re.compile(
    r"^(?:[-+]?(?:[0-9]+\.[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?|[-+]?[0-9]+[eE][-+]?[0-9]+"
    r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"
)
#: Booleans as YAML 1.2's core schema has them: true / false (any of three cases).
#: YAML 1.1's yes / no / on / off (booleans to PyYAML's loader) are text, which a true-or-false key
#: refuses ("allowed: true or false"): ``certify: off`` meant False silently.
TRUE_FALSE = re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$")
_INT_TAG, _FLOAT_TAG, _BOOL_TAG = "tag:yaml.org,2002:int", "tag:yaml.org,2002:float", "tag:yaml.org,2002:bool"
_StrictLoader.yaml_implicit_resolvers = {
    first: [(tag, rule) for tag, rule in rules if tag not in (_INT_TAG, _FLOAT_TAG, _BOOL_TAG)]
    for first, rules in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_StrictLoader.add_implicit_resolver(_INT_TAG, DECIMAL_INT, list("-+0123456789"))
_StrictLoader.add_implicit_resolver(_BOOL_TAG, TRUE_FALSE, list("tTfF"))


def _construct_int(loader: _StrictLoader, node: yaml.ScalarNode) -> int:
    """A YAML int in base 10 (PyYAML's reads a leading 0 as octal); one it cannot read
    (an explicit !!int of another form, more digits than Python converts: 4300) is a
    YAML error at its place, not a ValueError traceback."""
    try:
        return int(loader.construct_scalar(node), 10)
    except ValueError as err:
        problem = f"a number it cannot read ({err})"
        raise yaml.constructor.ConstructorError(None, None, problem, node.start_mark) from None


_StrictLoader.add_constructor(_INT_TAG, _construct_int)
_StrictLoader.add_implicit_resolver(_FLOAT_TAG, DECIMAL_FLOAT, list("-+0123456789."))


class _StrictDumper(yaml.SafeDumper):
    """A SafeDumper that quotes what ``_StrictLoader`` would read as another type: a
    string '1e3' (no number in YAML 1.1, so safe_dump wrote it bare, and the stored
    config then read back as 1000.0, a bad study name)."""


_StrictDumper.yaml_implicit_resolvers = {
    first: list(rules) for first, rules in _StrictLoader.yaml_implicit_resolvers.items()
}
# ... and a string YAML 1.1 reads as a boolean ('yes', 'off') is quoted too, so that a
# stored config reads the same in any YAML reader.
for _first, _rules in yaml.SafeLoader.yaml_implicit_resolvers.items():
    _StrictDumper.yaml_implicit_resolvers.setdefault(_first, []).extend(
        (tag, rule) for tag, rule in _rules if tag == _BOOL_TAG
    )


def dump_yaml(data: object) -> str:
    """``data`` as YAML that ``load_yaml`` reads back as it is (keys in their order)."""
    return yaml.dump(data, Dumper=_StrictDumper, sort_keys=False)


__all__ = [
    "AMPLITUDE_AXIS",
    "AXIS_NAMES",
    "Along",
    "along_names",
    "MAX_POINTS",
    "MAX_REFINE_LEVELS",
    "SCHEDULER_ALLOWED",
    "Axis",
    "ConfigError",
    "FixedValues",
    "ModelChoice",
    "RefineConfig",
    "RunConfig",
    "SolverConfig",
    "SweepConfig",
    "axis_names",
    "YAMLTooLarge",
    "config_from_dict",
    "load_config",
    "load_yaml",
    "refine_level_limit",
]
