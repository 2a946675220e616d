"""One parameter point end to end (``python -m pipeline simulate``): validate, run,
classify, and write the trajectory (Parquet, with the point's summary in its
metadata) and the paper's Figure 2/3 layout (PNG).

One engine does it all (solver.engine, resolved: the summary's 'engine'): the run,
its certification and the recorded trajectory, so that the figure shows the run the
summary describes. With numba (a sweep's default, auto) the point costs what one run
of a sweep costs: on the 3-link exact chain at lam 1.3 (11,650 steps of 0.086 s) the
run took 0.004 s against numpy's 4.6 s and the record 0.08 s against 4.6 s (one
process, pinned to one core, best of 3 interleaved rounds, kernels cached).

The point may use any model (``model={"name": ..., "variant": ..., "n_links": ...}``,
validated like a sweep file's ``model:`` section); parameters and initial values not
given take the model's defaults. The output files are named after the model and
every value that differs from its default (``point_name``), so two runs of
different points never overwrite each other.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from io import BytesIO
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pipeline.engines.registry import resolve_engine
from pipeline.engines.schedule import Schedule
from pipeline.models import DEFAULT_MODEL, REGISTRY, Model, Parameters
from pipeline.models.spec import LOAD, state_unit
from pipeline.study.budget import check_step_budget
from pipeline.study.config import SolverConfig, axis_names, config_from_dict
from pipeline.study.grid import batch_inputs, grid_values
from pipeline.study.simulate import RECORD_POINTS, record_trajectory, run_batch
from pipeline.study.store import write_atomic_bytes

if TYPE_CHECKING:
    import pandas as pd

#: The source name that errors about command-line values carry.
COMMAND_LINE = "command line"
#: Significant digits of the values in a point's file name.
NAME_DIGITS = 12


def point_name(model: Model, values: Mapping[str, float]) -> str:
    """A file stem naming the point: the model key, the load, and every other
    parameter or initial value that differs from the model's default, e.g.
    'ziegler-cubic_lam4_mu2' or 'chain5-exact_lam0.8_q3_0-0.05'."""
    defaults = {**model.defaults, **model.initial_defaults}
    parts = [model.key]
    for name in axis_names(model):
        value = float(values[name])
        if name == LOAD or value != defaults[name]:
            sep = "-" if "_" in name else ""
            parts.append(f"{name}{sep}{value:.{NAME_DIGITS}g}")
    return "_".join(parts)


def _state_text(values: Mapping[str, float], names: tuple[str, ...]) -> str:
    shown = [f"{values[name]:g}" for name in names]
    if len(shown) > 4:
        shown = [shown[0], shown[1], "…", shown[-1]]
    return "(" + ", ".join(shown) + ")"


def record_run(
    model: Model,
    params: Parameters,
    y0: np.ndarray,
    solver: SolverConfig,
    row: Mapping[str, object],
    engine: str,
) -> tuple[np.ndarray, np.ndarray]:
    """The decimated trajectory of the ONE run whose columns are ``row`` (its
    t_end_used and dt, s): times (M,) s and states (M, 2N), from the engine that
    classified it (``engine``, concrete: numpy or numba), so that the figure and the
    Parquet show the run the summary describes. numpy: its Recorder
    (``simulate.record_trajectory``); numba, whose integrator records nothing: the
    compiled RK4 flow of the shooting (``numba_flow.rk4``, the same steps), frozen
    where the classified run escaped (``recorded_path``)."""
    t_end, dt = float(row["t_end_used"]), float(row["dt"])
    if engine == "numpy":
        return record_trajectory(model, params, y0, solver, t_end, dt)
    from pipeline.engines import numba_flow

    schedule = Schedule.from_step(t_end, dt)
    module, prm = numba_flow.flow_module(model), numba_flow.parameter_rows(model, params)

    def advance(y: np.ndarray, steps: int, record: int) -> tuple[np.ndarray, np.ndarray]:
        return numba_flow.rk4(module, prm, y, schedule.dt, steps, record)

    escape = float(row["escape_time"])
    escape_step = int(np.rint(escape / schedule.dt[0])) if np.isfinite(escape) else None
    return recorded_path(advance, y0, schedule, escape_step)


#: Most numbers (states x 2N) one call of the compiled flow records: 32 MB.
RECORD_CALL_VALUES = 2**22


def recorded_path(
    advance, y0: np.ndarray, schedule: Schedule, escape_step: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``simulate.record_trajectory``'s records of one run of ``schedule`` from y0
    (2N, 1) by any RK4 flow ``advance(y, steps, record) -> (end, path)`` (the states
    after ``steps`` steps, and at the last record + 1 step points): the start and every
    ``stride``-th state (the Recorder's stride, at most RECORD_POINTS records), times
    min(k stride dt, t_end) s. A run that escaped at step ``escape_step`` (the
    classified run's escape_time / dt) holds its last state inside, that after
    escape_step - 1 steps, from there on, as the Recorder keeps it; it is integrated no
    further. Returns times (M,) s and states (M, 2N)."""
    step, n_steps = float(schedule.dt[0]), int(schedule.n_steps[0])
    stride = max(1, int(np.ceil(n_steps / RECORD_POINTS)))
    count = n_steps // stride
    last = n_steps if escape_step is None else min(max(escape_step - 1, 0), n_steps)
    integrated = min(count, last // stride)  # records that are integrated states
    states = np.empty((count + 1, y0.shape[0]))
    state = np.array(y0[:, :1], dtype=np.float64)
    states[0] = state[:, 0]
    per_call = max(1, RECORD_CALL_VALUES // (stride * y0.shape[0]))
    done = 0
    while done < integrated:
        records = min(per_call, integrated - done)
        steps = records * stride
        state, path = advance(state, steps, steps)
        states[done + 1 : done + 1 + records] = path[stride::stride, :, 0]
        done += records
    if integrated < count:  # escaped: the state after `last` steps from then on
        if last > integrated * stride:
            state, _ = advance(state, last - integrated * stride, 0)
        states[integrated + 1 :] = state[:, 0]
    times = np.minimum(step * (stride * np.arange(count + 1)), step * n_steps)
    return times, states


def run_point(config) -> tuple[dict[str, object], np.ndarray, np.ndarray]:
    """Run the single grid point of ``config``: its summary (label, the engine
    solver.engine resolved to, the point's parameters and initial values, amplitudes,
    growth rate, period, escape and decay times (None if never), linear abscissa,
    t_end_used, dt) and its recorded trajectory, times (M,) s and states (M, 2N), from
    the same engine (``record_run``)."""
    model = config.model.resolve()
    values = grid_values(config)
    params, y0 = batch_inputs(model, values)
    engine = resolve_engine(config.solver.engine)
    solver = dataclasses.replace(config.solver, engine=engine)  # one engine for the run and its record
    columns = run_batch(model, params, y0, solver, config.classifier)
    row = {name: columns[name][0] for name in columns}
    t, y = record_run(model, params, y0, solver, row, engine)

    def finite(value) -> float | None:
        return float(value) if np.isfinite(value) else None

    summary: dict[str, object] = {
        "label": str(row["label"]),
        "engine": engine,
        "model": model.variant,
        "model_name": model.name,
        "n_links": model.n_links,
        **{name: float(values[name][0]) for name in axis_names(model)},
        **{f"amplitude_{q}": float(row[f"amplitude_{q}"]) for q in model.coordinate_names},
        "growth_rate": float(row["growth_rate"]),
        "period": float(row["period"]),
        "escape_time": finite(row["escape_time"]),
        "decay_time": finite(row["decay_time"]),
        "certified": bool(row["certified"]),
        "cycle_status": str(row["cycle_status"]),
        "cycle_period": finite(row["cycle_period"]),
        "cycle_amplitude": finite(row["cycle_amplitude"]),
        "floquet_max": finite(row["floquet_max"]),
        "linear_abscissa": float(row["linear_abscissa"]),
        "t_end_used": float(row["t_end_used"]),
        "dt": float(row["dt"]),
    }
    return summary, t, y


def simulate_point(
    parameters: Mapping[str, float],
    initial: Mapping[str, float],
    solver: Mapping[str, object],
    out_dir: Path,
    model: Mapping[str, object] | None = None,
) -> tuple[dict[str, object], list[Path], pd.DataFrame]:
    """Run one point; return its summary (JSON-able), the files written and the
    trajectory frame written (``trajectory_frame``: the caller needs no read-back).

    ``parameters`` and ``initial``: values by name (a None value means "not given":
    the model's default); ``model``: the ``model:`` section (name, variant, n_links),
    the legacy ``solver["model"]`` as the variant. Inputs are validated exactly as a
    sweep file would be (``ConfigError`` on bad values), as a one-point grid over lam.
    """
    parameters = {k: v for k, v in parameters.items() if v is not None}
    initial = {k: v for k, v in initial.items() if v is not None}
    section = {k: v for k, v in (model or {}).items() if v is not None}
    if LOAD in parameters:
        load = parameters.pop(LOAD)
    else:  # the model's default load (an unknown model is reported by the config)
        definition = REGISTRY.get(section.get("name", DEFAULT_MODEL), REGISTRY[DEFAULT_MODEL])
        load = next(spec.default for spec in definition.parameters if spec.name == LOAD)
    raw = {
        "study": "simulate",
        "grid": {LOAD: {"values": [load]}},
        "parameters": parameters,
        "initial": initial,
        "solver": {k: v for k, v in solver.items() if v is not None},
    }
    if section:
        raw["model"] = section
    config = config_from_dict(raw, source=COMMAND_LINE)
    check_step_budget(config)  # ConfigError before any work
    chosen = config.model.resolve()
    summary, t, y = run_point(config)
    point = {name: summary[name] for name in axis_names(chosen)}
    stem = point_name(chosen, point)
    frame = trajectory_frame(chosen, t, y)
    out_dir.mkdir(parents=True, exist_ok=True)
    parquet_path = out_dir / f"{stem}.parquet"
    write_atomic_bytes(parquet_path, _trajectory_parquet(frame, summary))
    title = (
        f"{chosen.key}: λ = {point[LOAD]:g}, μ = {point['mu']:g}, c = {point['c']:g}, "
        f"q(0) = {_state_text(point, chosen.initial_names[: chosen.n_dof])} rad → {summary['label']}"
    )
    figure_path = out_dir / f"{stem}.png"
    from pipeline.report.plots import figure_metadata
    from pipeline.report.trajectory import trajectory_figure

    buffer = BytesIO()
    trajectory_figure(frame, title).savefig(buffer, format="png", dpi=110, metadata=figure_metadata("png"))
    write_atomic_bytes(figure_path, buffer.getvalue())
    return summary, [parquet_path, figure_path], frame


def trajectory_frame(model: Model, t: np.ndarray, y: np.ndarray) -> pd.DataFrame:
    """Columns t (s), q1..qN (rad), v1..vN (rad/s) from times (M,) and states (M, 2N)."""
    import pandas as pd

    return pd.DataFrame({"t": t, **{name: y[:, row] for row, name in enumerate(model.state_names)}})


def trajectory_fields(columns: Sequence[str]) -> dict[str, tuple[str, str]]:
    """(unit, description) of each trajectory column (t, q1..qN, v1..vN), as the
    results file's columns carry them (``store.columns_for``: angles rad, rates rad/s)."""
    fields: dict[str, tuple[str, str]] = {}
    for name in columns:
        if name == "t":
            fields[name] = ("s", "time since the start of the run")
        elif name.startswith("q"):
            fields[name] = (state_unit(name), f"{name} (link {name[1:]} angle from the vertical)")
        elif name.startswith("v"):
            fields[name] = (state_unit(name), f"{name} = d q{name[1:]} / dt (link {name[1:]} angular rate)")
        else:
            raise ValueError(f"trajectory column {name!r}; allowed: t, q1..qN, v1..vN")
    return fields


def _trajectory_parquet(frame, summary: Mapping[str, object]) -> bytes:
    """The trajectory as Parquet bytes, the point's summary (JSON) in the metadata
    under the key 'pipeline', each column's unit and description in its field
    metadata (keys b'unit', b'description', as a results file's: ``trajectory_fields``)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(frame, preserve_index=False)
    fields = trajectory_fields(table.column_names)
    table = table.cast(pa.schema(
        [field.with_metadata({b"unit": fields[field.name][0].encode(), b"description": fields[field.name][1].encode()})
         for field in table.schema],
        metadata=table.schema.metadata,
    ))  # fmt: skip
    meta = dict(table.schema.metadata or {})
    meta[b"pipeline"] = json.dumps({"summary": dict(summary)}).encode()
    sink = BytesIO()
    pq.write_table(table.replace_schema_metadata(meta), sink)
    return sink.getvalue()
