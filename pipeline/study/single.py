"""One parameter point end to end (``python -m pipeline simulate``): validate, run,
classify, and write the trajectory (Parquet) and the paper's Figure 2/3 layout (PNG).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.study.config import config_from_dict
from pipeline.study.grid import batch_inputs, grid_values
from pipeline.study.simulate import record_trajectory, run_batch
from pipeline.study.store import write_atomic_bytes
from pipeline.report.trajectory import trajectory_figure, trajectory_frame

#: The source name that errors about command-line values carry.
COMMAND_LINE = "command line"


def point_name(model: str, parameters: dict[str, float]) -> str:
    """A file stem naming the point, e.g. 'cubic_lam4_mu2_c1'."""
    return f"{model}_" + "_".join(f"{k}{parameters[k]:g}" for k in ("lam", "mu", "c"))


def simulate_point(
    parameters: dict[str, float],
    initial: dict[str, float],
    solver: dict[str, object],
    out_dir: Path,
) -> tuple[dict[str, object], list[Path]]:
    """Run one point; return its summary (JSON-able) and the files written.

    Inputs are validated exactly as a sweep file would be (``ConfigError`` on bad
    values), as a one-point grid over lam.
    """
    raw = {
        "study": "simulate",
        "grid": {"lam": {"values": [parameters["lam"]]}},
        "parameters": {k: v for k, v in parameters.items() if k != "lam"},
        "initial": dict(initial),
        "solver": {k: v for k, v in solver.items() if v is not None},
    }
    config = config_from_dict(raw, source=COMMAND_LINE)
    values = grid_values(config)
    params, y0 = batch_inputs(values)
    columns = run_batch(params, y0, config.solver, config.classifier)
    row = {name: columns[name][0] for name in columns}
    t, y = record_trajectory(params, y0, config.solver, float(row["t_end_used"]), float(row["dt"]))
    escape, decay = float(row["escape_time"]), float(row["decay_time"])
    summary: dict[str, object] = {
        "label": str(row["label"]),
        "model": config.solver.model,
        **{k: float(values[k][0]) for k in ("lam", "mu", "c", "kappa", "beta", "gamma")},
        **{k: float(values[k][0]) for k in ("q1_0", "q2_0", "v1_0", "v2_0")},
        "amplitude_q1": float(row["amplitude_q1"]),
        "amplitude_q2": float(row["amplitude_q2"]),
        "growth_rate": float(row["growth_rate"]),
        "period": float(row["period"]),
        "escape_time": escape if np.isfinite(escape) else None,
        "decay_time": decay if np.isfinite(decay) else None,
        "linear_abscissa": float(row["linear_abscissa"]),
        "t_end_used": float(row["t_end_used"]),
        "dt": float(row["dt"]),
    }
    stem = point_name(config.solver.model, summary)  # type: ignore[arg-type]
    frame = trajectory_frame(t, y)
    out_dir.mkdir(parents=True, exist_ok=True)
    parquet_path = out_dir / f"{stem}.parquet"
    write_atomic_bytes(parquet_path, frame.to_parquet(index=False))
    title = (
        f"{config.solver.model} model: λ = {summary['lam']:g}, μ = {summary['mu']:g}, c = {summary['c']:g}, "
        f"q(0) = ({summary['q1_0']:g}, {summary['q2_0']:g}) rad → {summary['label']}"
    )
    figure_path = out_dir / f"{stem}.png"
    from io import BytesIO

    buffer = BytesIO()
    trajectory_figure(frame, title).savefig(buffer, format="png", dpi=110)
    write_atomic_bytes(figure_path, buffer.getvalue())
    return summary, [parquet_path, figure_path]
