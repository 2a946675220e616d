"""Write the charts of a results file (``python -m pipeline plot``): the file
plumbing around ``pipeline.plots``, which only draws."""

from __future__ import annotations

from pathlib import Path

from pipeline.plots import charts_for, save_figure
from pipeline.store import read_results

#: Folder (beside the results file) that receives the charts by default.
FIGURES_FOLDER = "figures"
DEFAULT_FORMAT = "png"


def chart_paths(results: Path, names: list[str], out: Path | None, fmt: str | None) -> dict[str, Path]:
    """Where each chart goes: ``<results dir>/figures/<stem>-<chart>.<fmt>`` by
    default; with ``out`` the first chart (the stability map) goes to ``out`` and the
    others beside it as ``<out stem>-<chart><suffix>``."""
    if out is None:
        suffix = f".{fmt or DEFAULT_FORMAT}"
        folder = results.parent / FIGURES_FOLDER
        return {name: folder / f"{results.stem}-{name}{suffix}" for name in names}
    suffix = out.suffix or f".{fmt or DEFAULT_FORMAT}"
    first, *rest = names
    paths = {first: out if out.suffix else out.with_suffix(suffix)}
    paths.update({name: out.with_name(f"{out.stem}-{name}{suffix}") for name in rest})
    return paths


def write_charts(results: Path, out: Path | None = None, fmt: str | None = None) -> list[Path]:
    """Draw every chart that fits the table in ``results`` and save it; returns paths."""
    frame, _config = read_results(results)
    figures = charts_for(frame)
    if not figures:
        raise ValueError(f"{results}: nothing is swept, so there is no chart to draw")
    paths = chart_paths(results, list(figures), out, fmt)
    return [save_figure(figures[name], paths[name], fmt) for name in figures]
