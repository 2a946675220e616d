"""Write the charts of a results file (``python -m pipeline plot``): the file
plumbing around ``pipeline.report.plots``, which only draws.

Beyond ``plots.charts_for``: a table with a third swept axis of a few values gets one
set of charts per value (``<stem>-stability-mu0.5.png``); a table that sweeps beta
also gets the vanishing-damping chart lam_0(beta); a lam-q(0) map gets the Hopf
prediction of the cycle amplitude drawn over it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from pipeline.analysis.linear import flutter_load, vanishing_damping_load
from pipeline.report.plots import add_hopf_cycle, charts_for, damping_distribution_chart, save_figure, swept_axes
from pipeline.study.store import read_results

#: Folder (beside the results file) that receives the charts by default.
FIGURES_FOLDER = "figures"
DEFAULT_FORMAT = "png"
#: A third swept axis with at most this many values gets one chart set per value.
MAX_FACETS = 4
#: Points of the beta axis of the damping-distribution chart.
BETA_POINTS = 200


def chart_paths(
    results: Path, names: list[str], out: Path | None, fmt: str | None, folder: Path | None = None
) -> dict[str, Path]:
    """Where each chart goes: ``<folder>/<stem>-<chart>.<fmt>``, the folder being
    ``<results dir>/figures`` by default; with ``out`` the first chart (the stability
    map) goes to ``out`` and the others beside it as ``<out stem>-<chart><suffix>``."""
    if out is None:
        suffix = f".{fmt or DEFAULT_FORMAT}"
        folder = folder or results.parent / FIGURES_FOLDER
        return {name: folder / f"{results.stem}-{name}{suffix}" for name in names}
    suffix = out.suffix or f".{fmt or DEFAULT_FORMAT}"
    first, *rest = names
    paths = {first: out if out.suffix else out.with_suffix(suffix)}
    paths.update({name: out.with_name(f"{out.stem}-{name}{suffix}") for name in rest})
    return paths


def _value_tag(name: str, value: float) -> str:
    return f"{name}{value:g}"


def damping_chart(frame: pd.DataFrame) -> Figure:
    """lam_0(beta) over the table's beta range, with the finite-mu boundaries of the
    mu values in the table and the undamped load."""
    first = frame.iloc[0]
    beta = np.geomspace(frame["beta"].min(), frame["beta"].max(), BETA_POINTS)
    c, kappa, gamma = (float(first[k]) for k in ("c", "kappa", "gamma"))
    lam_0 = vanishing_damping_load(c, kappa, beta, gamma)
    curves = {float(mu): flutter_load(mu, c, kappa, beta, gamma) for mu in sorted(frame["mu"].unique()) if mu > 0}
    return damping_distribution_chart(beta, lam_0, float(flutter_load(0.0, c, kappa, 1.0, gamma)[0]), curves)


def figures_for(frame: pd.DataFrame) -> dict[str, Figure]:
    """Every chart of the table, by name."""
    swept = swept_axes(frame)
    figures: dict[str, Figure] = {}
    facet = min(swept, key=lambda axis: frame[axis].nunique()) if len(swept) == 3 else None
    if facet is not None and frame[facet].nunique() <= MAX_FACETS:
        for value in sorted(frame[facet].unique()):
            for name, fig in charts_for(frame[frame[facet] == value]).items():
                figures[f"{name}-{_value_tag(facet, value)}"] = fig
    else:
        figures.update(charts_for(frame))
    initial_axes = [axis for axis in swept if axis in ("q1_0", "q2_0")]
    if "stability" in figures and len(swept) == 2 and "lam" in swept and initial_axes:
        add_hopf_cycle(figures["stability"], frame, initial_axes[0])
    if "beta" in swept:
        figures["damping"] = damping_chart(frame)
    return figures


def write_charts(
    results: Path, out: Path | None = None, fmt: str | None = None, folder: Path | None = None
) -> list[Path]:
    """Draw every chart that fits the table in ``results`` and save it; returns paths."""
    frame, _config = read_results(results)
    figures = figures_for(frame)
    if not figures:
        raise ValueError(f"{results}: nothing is swept, so there is no chart to draw")
    paths = chart_paths(results, list(figures), out, fmt, folder)
    return [save_figure(figures[name], paths[name], fmt) for name in figures]
