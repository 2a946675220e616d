"""One parameter point end to end (``python -m pipeline simulate``): validate, run,
classify, and write the trajectory (Parquet, with the point's summary in its
metadata) and the paper's Figure 2/3 layout (PNG).

The point may use any model (``model={"name": ..., "variant": ..., "n_links": ...}``,
validated like a sweep file's ``model:`` section); parameters and initial values not
given take the model's defaults. The output files are named after the model and
every value that differs from its default (``point_name``), so two runs of
different points never overwrite each other.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from io import BytesIO
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pipeline.models import DEFAULT_MODEL, REGISTRY, Model
from pipeline.models.spec import LOAD
from pipeline.study.budget import check_step_budget
from pipeline.study.config import axis_names, config_from_dict

if TYPE_CHECKING:
    import pandas as pd
from pipeline.study.grid import batch_inputs, grid_values
from pipeline.study.simulate import record_trajectory, run_batch
from pipeline.study.store import write_atomic_bytes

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


def run_point(config) -> tuple[dict[str, object], np.ndarray, np.ndarray]:
    """Run the single grid point of ``config``: its summary (label, the point's
    parameters and initial values, amplitudes, growth rate, period, escape and decay
    times (None if never), linear abscissa, t_end_used, dt) and its recorded
    trajectory, times (M,) s and states (M, 2N)."""
    model = config.model.resolve()
    values = grid_values(config)
    params, y0 = batch_inputs(model, values)
    columns = run_batch(model, params, y0, config.solver, config.classifier)
    row = {name: columns[name][0] for name in columns}
    t, y = record_trajectory(model, params, y0, config.solver, float(row["t_end_used"]), float(row["dt"]))

    def finite(value) -> float | None:
        return float(value) if np.isfinite(value) else None

    summary: dict[str, object] = {
        "label": str(row["label"]),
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
        "cycle_period": finite(row["cycle_period"]),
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
    from pipeline.report.trajectory import trajectory_figure

    buffer = BytesIO()
    trajectory_figure(frame, title).savefig(buffer, format="png", dpi=110)
    write_atomic_bytes(figure_path, buffer.getvalue())
    return summary, [parquet_path, figure_path], frame


def trajectory_frame(model: Model, t: np.ndarray, y: np.ndarray) -> pd.DataFrame:
    """Columns t (s), q1..qN (rad), v1..vN (rad/s) from times (M,) and states (M, 2N)."""
    import pandas as pd

    return pd.DataFrame({"t": t, **{name: y[:, row] for row, name in enumerate(model.state_names)}})


def _trajectory_parquet(frame, summary: Mapping[str, object]) -> bytes:
    """The trajectory as Parquet bytes, the point's summary (JSON) in the metadata
    under the key 'pipeline'."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(frame, preserve_index=False)
    meta = dict(table.schema.metadata or {})
    meta[b"pipeline"] = json.dumps({"summary": dict(summary)}).encode()
    sink = BytesIO()
    pq.write_table(table.replace_schema_metadata(meta), sink)
    return sink.getvalue()
