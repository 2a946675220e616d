"""Adaptive refinement of a two-axis grid (``refine: {levels: K}``).

A coarse lattice (every 2^K-th point along each axis, plus the last) is run first.
Level by level, every lattice cell whose four corners disagree in label has the
points of the next finer lattice inside it run; a cell whose corners agree has its
interior filled from them (label and features copied from the cell's first corner,
the linear columns computed exactly) and those rows are marked ``inferred``. At
the finest level every point is either run or inferred. A region smaller than a
coarse cell that no corner touches can be missed: that is the price of skipping runs.

Which points run at a level depends only on the labels found before it, so a
refined sweep is as deterministic (and as resumable) as a full one. Its chunks go
through the sweep's ``ChunkRunner``, so a point another cache holds (a full or
refined sweep of the same point key, ``pipeline.study.reuse``) is reused, not run;
inferred rows are never cached, so they are never reused.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.analysis.linear import linear_label, spectral_abscissa
from pipeline.study.config import SweepConfig, axis_names, refine_level_limit
from pipeline.study.grid import Chunk, batch_inputs, grid_values
from pipeline.study.store import columns_for


def own_columns(model) -> tuple[str, ...]:
    """Columns that an inferred row takes from its grid point rather than from a
    corner: the point index, every parameter and initial value of ``model``."""
    return ("point", *axis_names(model))


def lattice(n: int, spacing: int) -> np.ndarray:
    """Indices 0, spacing, 2 spacing, ... along an axis of n points, and n - 1."""
    return np.unique(np.append(np.arange(0, n, spacing), n - 1))


def _flat(shape: tuple[int, int], rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    return np.ravel_multi_index(np.meshgrid(rows, cols, indexing="ij"), shape).ravel()


def refined_frame(config: SweepConfig, runner) -> pd.DataFrame:
    """All rows of the grid of ``config``: run where needed, inferred elsewhere."""
    shape = config.shape
    if len(shape) != 2:
        raise ValueError("adaptive refinement needs exactly two grid axes")
    # Levels past the grid's limit only repeat its corners (config refuses them; a
    # RefineConfig built by hand is clamped, so 2^levels never overflows an index).
    levels = min(config.refine.levels, refine_level_limit(shape))
    spacing = 2**levels
    size = config.run.chunk_size
    codes = np.full(shape, -1, dtype=np.int64)  # label code per grid point, -1 unknown
    source = np.full(shape, -1, dtype=np.int64)  # flat index of the row each point copies
    computed = np.zeros(shape, dtype=bool)
    rows: list[pd.DataFrame] = []

    def run(points: np.ndarray, level: int) -> None:
        points = np.unique(points[~computed.ravel()[points]])
        if points.size == 0:
            return
        chunks = [_chunk(f"refine{level:02d}", points[i : i + size]) for i in range(0, points.size, size)]
        frame = runner.run(chunks)
        rows.append(frame)
        index = np.unravel_index(frame["point"].to_numpy(), shape)
        codes[index] = frame["label"].cat.codes.to_numpy()
        source[index] = frame["point"].to_numpy()
        computed[index] = True

    run(_flat(shape, lattice(shape[0], spacing), lattice(shape[1], spacing)), levels)
    level = levels
    while spacing > 1:
        i_lat, j_lat = lattice(shape[0], spacing), lattice(shape[1], spacing)
        finer = spacing // 2
        needed: list[np.ndarray] = []
        corners = codes[np.ix_(i_lat, j_lat)]
        agree = (
            (corners[:-1, :-1] == corners[1:, :-1])
            & (corners[:-1, :-1] == corners[:-1, 1:])
            & (corners[:-1, :-1] == corners[1:, 1:])
        )
        for a, b in zip(*np.nonzero(agree), strict=True):
            i0, i1, j0, j1 = i_lat[a], i_lat[a + 1], j_lat[b], j_lat[b + 1]
            block = (slice(i0, i1 + 1), slice(j0, j1 + 1))
            unknown = codes[block] < 0
            codes[block][unknown] = corners[a, b]
            source[block][unknown] = np.ravel_multi_index((i0, j0), shape)
        for a, b in zip(*np.nonzero(~agree), strict=True):
            i0, i1, j0, j1 = i_lat[a], i_lat[a + 1], j_lat[b], j_lat[b + 1]
            rows_fine = lattice(i1 - i0 + 1, finer) + i0
            cols_fine = lattice(j1 - j0 + 1, finer) + j0
            needed.append(_flat(shape, rows_fine, cols_fine))
        level -= 1
        if needed:
            run(np.concatenate(needed), level)
        spacing = finer
    ran = pd.concat(rows, ignore_index=True).set_index("point", drop=False)
    inferred_points = np.flatnonzero(~computed.ravel())
    runner.bar.update(inferred_points.size)
    if inferred_points.size == 0:
        return ran.sort_index().reset_index(drop=True)
    model = config.model.resolve()
    copies = ran.loc[source.ravel()[inferred_points]].reset_index(drop=True)
    values = grid_values(config, points=inferred_points)
    for name in own_columns(model):
        copies[name] = values[name]
    params, _ = batch_inputs(model, values)
    abscissa = spectral_abscissa(model, params)
    copies["linear_abscissa"] = abscissa
    copies["linear_label"] = pd.Categorical(
        linear_label(model, params, abscissa), categories=ran["linear_label"].cat.categories
    )
    copies["inferred"] = True
    frame = pd.concat([ran.reset_index(drop=True), copies], ignore_index=True)
    return frame.sort_values("point").reset_index(drop=True)[list(columns_for(model))]


def _chunk(prefix: str, points: np.ndarray):
    return Chunk(f"{prefix}-{int(points[0]):010d}-{int(points[-1]):010d}-{points.size}", points)
