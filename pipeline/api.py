"""The Python front door: run a study, a single point or the linear boundary from a
notebook, and get back objects rather than files.

* ``sweep(config, *, in_memory=False, **overrides) -> Study``: a sweep file, a mapping
  or a ``SweepConfig``, with keyword overrides; ``in_memory=True`` writes nothing (no
  results file, no chunk cache).
* ``read(path) -> Study``: a results Parquet file written by a sweep.
* ``simulate(**values) -> Simulation``: one parameter point, its trajectory and summary
  (files only with ``out=``).
* ``boundary(**values) -> DataFrame``: the critical load lam_cr (and its kind) from the
  eigenvalues, or with ``limit=True`` the vanishing-damping load lam_0.

Everything here calls the functions the command line calls (``pipeline.study`` and
``pipeline.analysis``), so a notebook and ``python -m pipeline`` give the same numbers.
"""

from __future__ import annotations

import os
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.models import DEFAULT_MODEL, Model, get_model
from pipeline.study.config import (
    MODEL_KEYS,
    RUN_DEFAULTS,
    SOLVER_DEFAULTS,
    SOLVER_KEYS,
    ConfigError,
    SweepConfig,
    check_no_basins,
    config_from_dict,
    load_config,
)

if TYPE_CHECKING:
    import pandas as pd
    import xarray as xr
    from matplotlib.figure import Figure

ConfigLike = SweepConfig | Mapping[str, Any] | str | os.PathLike
#: Keyword overrides of ``sweep`` that are top-level config keys.
TOP_OVERRIDES: tuple[str, ...] = ("study", "description", "output", "grid")
#: Keyword overrides of ``sweep`` for the ``model:`` section (``model="chain"`` is its name).
MODEL_OVERRIDES: dict[str, str] = {"model": "model.name", **{k: f"model.{k}" for k in MODEL_KEYS if k != "name"}}
#: Keyword overrides of ``sweep`` for the ``refine:`` section.
REFINE_OVERRIDES: dict[str, str] = {"levels": "refine.levels"}
_INITIAL = re.compile(r"[qv]\d+_0")


# --------------------------------------------------------------------------- Study


@dataclass(frozen=True, eq=False)
class Study:
    """A swept study: the results table, the validated config it was computed from,
    the model, and the Parquet file it lives in (None for a study run in memory).

    ``frame`` has one row per grid point (the columns of ``store.columns_for(model)``;
    units are in the README and in ``to_xarray()``'s attributes); grid values are
    stored exactly as the config resolved them, so ``frame[frame.mu == 0.15]`` works.
    """

    frame: pd.DataFrame
    config: SweepConfig
    model: Model
    path: Path | None = None

    def label_counts(self) -> dict[str, int]:
        """Runs per label, every label of the table's categories (zeros included), in
        the categories' order."""
        counts = self.frame["label"].value_counts(sort=False)
        return {str(label): int(count) for label, count in counts.items()}

    def to_xarray(self) -> xr.Dataset:
        """The table as an xarray Dataset over the grid axes (``pipeline.study.export``):
        coordinates exactly the axis values, units and descriptions as attributes,
        labels as coded integers with CF ``flag_values`` / ``flag_meanings``."""
        from pipeline.study.export import to_xarray

        return to_xarray(self.frame, self.config, self.model)

    def charts(
        self,
        *,
        column: str | None = None,
        at: Mapping[str, float | str] | None = None,
        x: str | None = None,
        y: str | None = None,
        references: bool | str = "auto",
        style: str | None = "default",
        figsize: tuple[float, float] | None = None,
    ) -> dict[str, Figure]:
        """Every chart ``python -m pipeline plot`` would draw for this table, by name
        (e.g. 'stability', 'amplitude'; 'bifurcation', 'growth' for one swept axis;
        'map-<column>' with ``column``). ``at``: the slice of a sweep over more than two
        axes (e.g. ``{"kappa": 2}``); ``style``: 'default' or 'paper' (one journal
        column); ``figsize`` in inches. Figures are plain matplotlib Figures (no pyplot)."""
        import warnings

        from pipeline.report import charts as report_charts
        from pipeline.report import plots

        rc = {"figure.figsize": tuple(figsize)} if figsize is not None else {}
        with plots.plot_style(style, **rc), warnings.catch_warnings():
            warnings.simplefilter("default", UserWarning)  # a slice warning is said, never raised
            return report_charts.figures_for(
                self.frame, self.model, at=at, column=column, x=x, y=y, references=references
            )

    def chart(self, name: str | None = None, **options: Any) -> Figure:
        """One chart (a matplotlib Figure): ``name`` as in :meth:`charts` (default the
        first: the stability map of a two-axis sweep); ``options`` as in :meth:`charts`."""
        figures = self.charts(**options)
        if not figures:
            raise ValueError("nothing is swept outside 'at', so there is no chart to draw")
        if name is None:
            return next(iter(figures.values()))
        if name not in figures:
            raise ValueError(f"chart {name!r}; allowed: {', '.join(figures)}")
        return figures[name]


def _config_of(config: ConfigLike, overrides: Mapping[str, object]) -> SweepConfig:
    dotted = sweep_overrides(overrides)
    if isinstance(config, SweepConfig):
        return config.with_overrides(dotted) if dotted else config
    if isinstance(config, Mapping):
        return config_from_dict(config, overrides=dotted)
    if isinstance(config, str | os.PathLike):
        return load_config(config, dotted)
    raise TypeError(f"config must be a path, a mapping or a SweepConfig, got {type(config).__name__}")


def sweep_overrides(overrides: Mapping[str, object]) -> dict[str, object]:
    """Dotted config keys of ``sweep``'s keyword overrides. A keyword names: a solver
    key (``t_end``, ``dt``, ``engine``...), a run key (``n_jobs``, ``chunk_size``,
    ``backend``), a classifier threshold, ``levels`` (refine), ``model`` / ``variant`` /
    ``n_links``, ``study`` / ``description`` / ``output`` / ``grid`` (the whole
    section), or else a parameter or initial value of the model (``mu=0.3``,
    ``q1_0=0.02``: fixed values). A double underscore is a dot: ``solver__t_end=100``.
    ``None`` means "not given"."""
    dotted: dict[str, object] = {}
    for name, value in overrides.items():
        key = name.replace("__", ".") if "__" in name else bare_key(name)
        if key == "output" and value is not None:
            value = str(value)
        dotted[key] = value
    return dotted


def bare_keys() -> dict[str, str]:
    """The dotted config key of each bare name that is not a parameter or an initial
    value: solver, run and classifier keys, ``levels``, ``model`` / ``variant`` /
    ``n_links`` and ``study`` / ``description`` / ``output`` / ``grid``."""
    from pipeline.classification.classify import Thresholds

    keys: dict[str, str] = {name: f"solver.{name}" for name in SOLVER_KEYS if name != "model"}
    keys.update({name: f"run.{name}" for name in RUN_DEFAULTS})
    keys.update({f.name: f"classifier.{f.name}" for f in fields(Thresholds)})
    keys.update({name: name for name in TOP_OVERRIDES})
    keys.update(MODEL_OVERRIDES)
    keys.update(REFINE_OVERRIDES)
    return keys


def bare_key(name: str) -> str:
    """The dotted config key of the bare override ``name`` (``bare_keys``; any other
    name: ``initial.NAME`` for q1_0 / v2_0 ..., else ``parameters.NAME``)."""
    keys = bare_keys()
    if name in keys:
        return keys[name]
    return f"{'initial' if _INITIAL.fullmatch(name) else 'parameters'}.{name}"


def _in_memory_frame(config: SweepConfig, progress: bool) -> pd.DataFrame:
    """Every row of the sweep of ``config``, computed here (worker threads or loky
    processes as ``config.run`` says; the dask backend runs in this process), nothing
    written."""
    from tqdm import tqdm

    from pipeline.study.grid import grid_chunks
    from pipeline.study.refine import refined_frame
    from pipeline.study.store import columns_for

    model = config.model.resolve()
    with tqdm(total=config.n_points, unit="run", disable=not progress, file=sys.stderr) as bar:
        runner = _MemoryRunner(config, bar)
        if config.refine.levels > 0:
            frame = refined_frame(config, runner)
        else:
            frame = runner.run(grid_chunks(config.n_points, config.run.chunk_size))
    return frame[list(columns_for(model))]


class _MemoryRunner:
    """The ``run(chunks) -> frame`` of ``sweep.ChunkRunner``, without a cache:
    ``sweep.chunk_columns`` per chunk, the columns typed as the stored chunks are."""

    def __init__(self, config: SweepConfig, bar) -> None:
        self.config, self.bar = config, bar

    def run(self, chunks: list) -> pd.DataFrame:
        import joblib

        from pipeline.study.store import frame_from_tables, to_table
        from pipeline.study.sweep import chunk_columns

        config, model = self.config, self.config.model.resolve()
        run = config.run
        parallel = run.backend in ("threads", "loky") and run.n_jobs != 1 and len(chunks) > 1
        from pipeline.study.kernels import load_kernels, missing_kernels, needed_kernels

        in_process = not parallel or run.backend == "threads"  # else loky workers load them
        load_kernels(config, needed_kernels(config) if in_process else missing_kernels(config))  # once, not per worker
        tables = []
        if parallel:
            backend = "threading" if run.backend == "threads" else "loky"
            with joblib.parallel_config(backend=backend, inner_max_num_threads=1 if backend == "loky" else None):
                jobs = joblib.Parallel(n_jobs=run.n_jobs, return_as="generator")
                for chunk, columns in zip(
                    chunks, jobs(joblib.delayed(chunk_columns)(config, c.points) for c in chunks), strict=True
                ):
                    tables.append(to_table(columns, model))
                    self.bar.update(chunk.points.size)
        else:
            for chunk in chunks:
                tables.append(to_table(chunk_columns(config, chunk.points), model))
                self.bar.update(chunk.points.size)
        return frame_from_tables(tables, model)


def _check_environment() -> None:
    """SOURCE_DATE_EPOCH, when set, must be seconds (``store.pinned_epoch``): checked
    before anything imports scipy, whose numpy.f2py fails on it with a traceback."""
    from pipeline.study.store import pinned_epoch

    pinned_epoch()


def sweep(
    config: ConfigLike,
    *,
    in_memory: bool = False,
    force: bool = False,
    progress: bool = False,
    **overrides: Any,
) -> Study:
    """Run the sweep of ``config`` (a YAML path, a mapping as a sweep file would hold,
    or a ``SweepConfig``) with keyword ``overrides`` (see :func:`sweep_overrides`, e.g.
    ``t_end=100``, ``mu=0.3``, ``grid={"lam": {"start": 0.5, "stop": 5, "num": 20}}``).

    By default the results go to the config's ``output`` Parquet file through the
    chunk cache (``run_sweep``: resumable, a repeated sweep costs nothing; ``force``
    recomputes). ``in_memory=True`` computes every point here and writes no file at
    all (``Study.path`` is None). ``progress``: a progress bar on stderr (and a note
    before numba compiles the model's kernel for the first time). Bad input
    raises ``ConfigError`` (one line naming the key and the allowed values)."""
    _check_environment()
    chosen = _config_of(config, overrides)
    check_no_basins(chosen)
    model = chosen.model.resolve()
    if progress:  # the bar and its ETA start after a first compilation, which is said
        from pipeline.study.kernels import compile_kernels

        compile_kernels(chosen, force=force, cache=not in_memory, say=_say)
    if in_memory:
        return Study(_in_memory_frame(chosen, progress), chosen, model, None)
    from pipeline.study.sweep import run_sweep

    inputs = (chosen.source,) if chosen.source is not None else ()
    outcome = run_sweep(chosen, force=force, progress=progress, inputs=inputs)
    return Study(outcome.frame, chosen, model, Path(outcome.path))


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def read(path: str | os.PathLike) -> Study:
    """The study stored in a results Parquet file (``store.read_results``): its table,
    its config (validated again) and its model. Raises ``store.ResultsError`` (one
    line) for a file that is not a results table of this pipeline."""
    from pipeline.study.store import read_results

    path = Path(path)
    frame, raw = read_results(path, grid=True)
    config = config_from_dict(raw, source=str(path))
    return Study(frame, config, config.model.resolve(), path)


# --------------------------------------------------------------------------- one point


@dataclass(frozen=True, eq=False)
class Simulation:
    """One simulated point: its ``summary`` (label, every parameter and initial value,
    amplitudes rad, growth rate 1/s, period s, escape / decay time s or None, the
    linear abscissa 1/s, the duration and step used, s), its ``trajectory`` (columns
    t s, q1..qN rad, v1..vN rad/s, decimated), the model, and the files written
    (empty unless ``simulate(out=...)``)."""

    summary: dict[str, Any]
    trajectory: pd.DataFrame
    model: Model
    paths: tuple[Path, ...] = field(default=())

    @property
    def label(self) -> str:
        return str(self.summary["label"])

    def chart(self, *, figsize: tuple[float, float] | None = None, style: str | None = "default") -> Figure:
        """The paper's Figure 2/3 layout of the trajectory (time series, phase plane)."""
        from pipeline.report.plots import plot_style
        from pipeline.report.trajectory import trajectory_figure

        with plot_style(style):
            return trajectory_figure(self.trajectory, _title(self.model, self.summary), figsize=figsize)


def _title(model: Model, summary: Mapping[str, Any]) -> str:
    shown = ", ".join(f"{summary[name]:g}" for name in model.initial_names[: model.n_dof][:4])
    return (
        f"{model.key}: λ = {summary['lam']:g}, μ = {summary['mu']:g}, c = {summary['c']:g}, "
        f"q(0) = ({shown}) rad → {summary['label']}"
    )


def _point_values(model_name: str, n_links: int | None, values: dict[str, Any]) -> tuple[dict, dict]:
    """(parameters, initial values) by name from ``simulate``'s keywords; ``q0`` /
    ``v0``: one value for every link or one per link."""
    from pipeline.models import REGISTRY

    definition = REGISTRY.get(model_name)
    links = n_links or (definition.default_n_links if definition is not None else 2)
    parameters: dict[str, Any] = {}
    initial: dict[str, Any] = {}
    for letter in ("q", "v"):
        given = values.pop(f"{letter}0", None)
        if given is None:
            continue
        many = list(np.atleast_1d(np.asarray(given, dtype=float)))
        if len(many) not in (1, links):
            raise ConfigError("<arguments>", f"{letter}0", f"has {len(many)} values", f"1 or {links} (one per link)")
        many = many * links if len(many) == 1 else many
        initial.update({f"{letter}{i}_0": float(v) for i, v in enumerate(many, start=1)})
    for name, value in values.items():
        (initial if _INITIAL.fullmatch(name) else parameters)[name] = value
    return parameters, initial


def simulate(
    model: str = DEFAULT_MODEL,
    *,
    variant: str | None = None,
    n_links: int | None = None,
    t_end: float = 400.0,
    t_max: float | None = None,
    dt: float | str = "auto",
    escape_radius: float = SOLVER_DEFAULTS["escape_radius"],
    engine: str = SOLVER_DEFAULTS["engine"],
    out: str | os.PathLike | None = None,
    force: bool = False,
    **values: Any,
) -> Simulation:
    """Run one parameter point of ``model`` ('ziegler' or 'chain'; ``variant`` 'cubic'
    or 'exact'; ``n_links``) and classify it, as ``python -m pipeline simulate`` does.

    ``values``: parameters and initial values by name (``lam=4, mu=2, q1_0=0.02``;
    ``q0=0.01`` or ``q0=[...]`` sets every initial angle, rad, ``v0`` every rate,
    rad/s); the rest take the model's defaults. ``t_end`` s (undecided runs are
    extended up to ``t_max``, default 4 x t_end), ``dt`` s or 'auto', ``escape_radius``
    rad; ``engine`` 'auto' (a sweep's default: numba if installed), 'numpy' or 'numba'
    runs, certifies and records the point (the summary's 'engine' says which). With
    ``out`` (a folder) the trajectory Parquet and the PNG figure are written there too,
    named after every value that differs from the defaults; an existing file there that
    is not an earlier output of ``simulate`` is replaced only with ``force`` (else
    ``store.OutputPathError``, before any work).
    Bad input raises ``ConfigError``."""
    _check_environment()
    from pipeline.study.single import simulate_point

    section = {"name": model, "variant": variant, "n_links": n_links}
    parameters, initial = _point_values(model, n_links, dict(values))
    solver = {"t_end": t_end, "t_max": t_max, "dt": dt, "escape_radius": escape_radius, "engine": engine}
    if out is not None:
        from pipeline.study.figure_files import check_replaceable

        trajectory_path, figure_path = point_files(point_config(section, parameters, initial, solver), out)
        check_replaceable(trajectory_path, "trajectory", force=force)
        check_replaceable(figure_path, "figure", force=force)
        summary, written, trajectory = simulate_point(
            parameters, initial, solver=solver, out_dir=Path(out), model=section
        )
        chosen = get_model(str(summary["model_name"]), str(summary["model"]), int(summary["n_links"]))
        return Simulation(summary, trajectory, chosen, tuple(written))
    return _simulate_in_memory(section, parameters, initial, solver)


def point_config(section: Mapping, parameters: Mapping, initial: Mapping, solver: Mapping) -> SweepConfig:
    """The one-point config ``single.simulate_point`` runs (a grid over lam of one
    value; None values: not given), validated (``ConfigError`` on bad values)."""
    from pipeline.models import REGISTRY
    from pipeline.models.spec import LOAD
    from pipeline.study.single import COMMAND_LINE

    chosen_section = {k: v for k, v in section.items() if v is not None}
    parameters = {k: v for k, v in parameters.items() if v is not None}
    if LOAD in parameters:
        load = parameters.pop(LOAD)
    else:
        definition = REGISTRY.get(chosen_section.get("name", DEFAULT_MODEL), REGISTRY[DEFAULT_MODEL])
        load = next(spec.default for spec in definition.parameters if spec.name == LOAD)
    raw: dict[str, Any] = {
        "study": "simulate",
        "grid": {LOAD: {"values": [load]}},
        "parameters": parameters,
        "initial": {k: v for k, v in initial.items() if v is not None},
        "solver": {k: v for k, v in solver.items() if v is not None},
        "model": chosen_section,
    }
    return config_from_dict(raw, source=COMMAND_LINE)


def point_files(config: SweepConfig, out: str | os.PathLike) -> tuple[Path, Path]:
    """The trajectory (.parquet) and figure (.png) paths ``single.simulate_point``
    writes for the one-point ``config`` into the folder ``out`` (``single.point_name``)."""
    from pipeline.study.config import axis_names
    from pipeline.study.grid import grid_values
    from pipeline.study.single import point_name

    model = config.model.resolve()
    values = grid_values(config)
    stem = point_name(model, {name: float(values[name][0]) for name in axis_names(model)})
    return Path(out) / f"{stem}.parquet", Path(out) / f"{stem}.png"


def _simulate_in_memory(section: dict, parameters: dict, initial: dict, solver: dict) -> Simulation:
    """``single.simulate_point`` without its files: the same one-point config (a grid
    over lam of one value), run, classification and summary."""
    from pipeline.study.single import run_point, trajectory_frame

    config = point_config(section, parameters, initial, solver)
    model = config.model.resolve()
    summary, t, y = run_point(config)
    return Simulation(summary, trajectory_frame(model, t, y), model, ())


# --------------------------------------------------------------------------- boundary


#: ``boundary``'s own defaults, not the model's: without ``limit`` the damping mu is 0
#: (the undamped column: its flutter load, Ziegler's 7/2 - sqrt 2 for the two bars)
#: unless given, as ``python -m pipeline boundary`` documents it; the model's mu (0.1,
#: simulate's) would give a damped column's load. With ``limit`` the damping values
#: give the direction in which damping vanishes (default mu = 1, the others 0).
BOUNDARY_DEFAULTS: dict[str, float] = {"mu": 0.0}
#: Points ``boundary`` evaluates at once for a model of two degrees of freedom (the
#: ziegler column); a model of N takes 4 / N^2 of it, at least one (``boundary_batch``).
#: Each point costs its load search's arrays (the scan's 241 loads, its candidate
#: loads, their eigenvalues): tracemalloc peak per point measured 2026-12-15, damped
#: (undamped a little less), 130 kB at N = 2, 0.92 MB at N = 6, 9.4 MB at N = 20, 37 MB
#: at N = 40, about 25-32 kB x N^2, so a batch holds at most about 67 MB at any N.
#: 5001 points of the column: 647 MB traced (720 MB resident) in one batch, 67 MB in
#: batches of 512, in 0.55x the time (one process, interleaved; per-point time is flat
#: from 100 points on, tiny batches pay a per-call cost). Every point's loads depend
#: only on its own values, so the table is the same however the points are batched.
BOUNDARY_BATCH = 512


class UnknownParameterError(TypeError):
    """A keyword of ``boundary`` that names no parameter of the model (a TypeError, as
    Python's own for an unexpected keyword); ``name``, ``model`` (its key) and
    ``allowed`` (the parameters it takes) as attributes."""

    def __init__(self, name: str, model: str, allowed: str) -> None:
        self.name, self.model, self.allowed = name, model, allowed
        super().__init__(f"{name} is not a parameter of {model}; allowed: {allowed}")


#: The source ``boundary``'s ConfigErrors name: its keyword arguments.
ARGUMENTS = "<arguments>"


def boundary_values(model: Model, values: Mapping[str, Any], limit: bool = False) -> dict[str, np.ndarray]:
    """``boundary``'s parameter values for ``model``, checked and broadcast together
    (numpy broadcasting: a (2, 1) mu and a (3,) c give 6 points), then flattened:
    1-d arrays by name, in the model's parameter order, mu = 0 added unless given or
    ``limit`` (``BOUNDARY_DEFAULTS``). Raises TypeError for lam,
    ``UnknownParameterError`` for a name the model lacks and ``ConfigError`` (key: the
    parameter's name, or ``limit``) for a value outside its range, lists that do not
    broadcast, or a damping direction of zero with ``limit``."""
    if "lam" in values:
        raise TypeError("boundary() searches the load lam; do not give it")
    unknown = sorted(set(values) - set(model.parameter_names))
    if unknown:
        raise UnknownParameterError(unknown[0], model.key, ", ".join(n for n in model.parameter_names if n != "lam"))
    defaults = {} if limit else {k: v for k, v in BOUNDARY_DEFAULTS.items() if k in model.parameter_names}
    given = {**defaults, **values}
    arrays: dict[str, np.ndarray] = {}
    for name in (n for n in model.parameter_names if n in given):
        spec = model.spec(name)
        try:
            raw = np.asarray(given[name])
            if raw.dtype.kind not in "iuf":  # bool, complex, text: not a real number
                raise TypeError(raw.dtype)
            array = np.atleast_1d(raw.astype(float))
        except (TypeError, ValueError):
            raise ConfigError(ARGUMENTS, name, "is not a real number", spec.allowed()) from None
        bad = [v for v in array.ravel() if not spec.admits(float(v))]
        if bad:
            raise ConfigError(ARGUMENTS, name, f"{bad[0]:g} is outside its range", spec.allowed())
        arrays[name] = array
    try:
        broadcast = np.broadcast_arrays(*arrays.values()) if arrays else []
        arrays = {name: array.ravel() for name, array in zip(arrays, broadcast, strict=True)}
    except ValueError:
        raise ConfigError(
            ARGUMENTS, ", ".join(arrays), "list arguments must have equal lengths or length 1",
            "lists of one length, and single values (broadcast to it)",
        ) from None  # fmt: skip
    if limit:
        # The direction in which damping vanishes: mu = 1 and the other dampers 0
        # unless given (linear.vanishing_damping_estimate); all zero has none.
        damping = [spec.name for spec in model.parameters if spec.damping]
        direction = [np.abs(arrays.get(name, 1.0 if name == "mu" else 0.0)) for name in damping]
        if np.any(sum(np.broadcast_arrays(*direction)) == 0):
            raise ConfigError(
                ARGUMENTS, "limit", f"the damping direction ({', '.join(damping)}) is zero",
                "damping values, not all 0, that give the direction in which damping vanishes",
            )  # fmt: skip
    return arrays


def boundary(
    model: str = DEFAULT_MODEL,
    *,
    variant: str = "cubic",
    n_links: int | None = None,
    limit: bool = False,
    lam_max: float | None = None,
    **values: float | Sequence[float] | np.ndarray,
) -> pd.DataFrame:
    """The linear stability boundary of ``model`` at the parameter ``values`` (scalars
    or arrays, broadcast together; every parameter but lam, the rest the model's
    defaults except mu = 0, the undamped column, unless given: ``BOUNDARY_DEFAULTS``),
    one row per point; ``python -m pipeline boundary`` prints this table.

    Default: the first interval lam_stable <= lam < lam_cr on which q = 0 is stable
    (``analysis.linear.stability_window``): ``lam_cr``, the load at which q = 0 loses
    stability (NaN where it stays stable up to ``lam_max`` or is never stable), and
    ``kind``, how (flutter | divergence | none: no lam_cr); ``lam_stable``, where the
    interval starts (0 where q = 0 is stable unloaded; otherwise the load that
    restabilises it, e.g. a column buckled by its own weight, gamma; NaN: stable
    nowhere in [0, lam_max]), and ``below``, how q = 0 is unstable for
    lam < lam_stable (divergence | flutter; none: stable from lam = 0).
    ``limit=True``: ``lam_0``, the limit of lam_cr as the damping vanishes along the
    direction the damping values give (default mu = 1, the others 0;
    ``vanishing_damping_estimate``), with ``error`` and ``kind`` (flutter; none where
    no lam_0 was found). Columns: the parameters given (and mu when defaulted), in the
    model's order, then ``lam_cr``/``lam_0``, ``p_cr``/``p_0`` (the chain's load N^2
    lam) and ``kind`` (``error`` before it with ``limit``); by default then
    ``lam_stable``, ``p_stable`` and ``below``. Bad values: ``boundary_values``."""
    import pandas as pd

    from pipeline.analysis.linear import stability_window, vanishing_damping_estimate

    chosen = get_model(model, variant, n_links)
    flat = boundary_values(chosen, values, limit)
    scale = chosen.n_dof**2

    def loads(points: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The load columns of ``points`` (one batch)."""
        if limit:
            lam, error = vanishing_damping_estimate(chosen, **points)
            kind = np.where(np.isfinite(lam), "flutter", "none")
            return {"lam_0": lam, "p_0": scale * lam, "error": error, "kind": kind}
        window = stability_window(chosen, lam_max, **points)
        return {
            "lam_cr": window.lam_cr, "p_cr": scale * window.lam_cr, "kind": window.kind.astype(str),
            "lam_stable": window.lam_stable, "p_stable": scale * window.lam_stable, "below": window.below.astype(str),
        }  # fmt: skip

    return pd.DataFrame({**flat, **in_batches(flat, boundary_batch(chosen), loads)})


def boundary_batch(model: Model) -> int:
    """Points ``boundary`` evaluates at once for ``model``: BOUNDARY_BATCH x 4 / N^2
    (N its degrees of freedom: the memory per point grows as N^2), at least 1."""
    return max(1, BOUNDARY_BATCH * 4 // model.n_dof**2)


def in_batches(
    flat: dict[str, np.ndarray], size: int, compute: Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]]
) -> dict[str, np.ndarray]:
    """``compute`` of the points ``flat`` (1-d arrays of one length), ``size`` points
    at a time, its columns concatenated in order: the same columns as
    ``compute(flat)`` (one call where there are at most ``size`` points, or none: the
    analysis's single default point). Bounds the memory of a long list of values."""
    n = len(next(iter(flat.values()))) if flat else 0
    if n <= size:
        return compute(flat)
    starts = range(0, n, size)
    parts = [compute({name: array[start : start + size] for name, array in flat.items()}) for start in starts]
    return {name: np.concatenate([part[name] for part in parts]) for name in parts[0]}
