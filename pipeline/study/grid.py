"""The parameter grid of a sweep: the Cartesian product of its axes, in C order
(the last axis varies fastest), and its cutting into chunks.

Points are made from the config and an index range only, so a chunk sent to a
worker (or a Dask cluster) carries nothing but the config and two integers.
"""

from __future__ import annotations

import numpy as np

from pipeline.study.config import SweepConfig
from pipeline.models.legacy import INITIAL_NAMES, PARAMETER_NAMES, Parameters


def grid_values(
    config: SweepConfig, start: int = 0, stop: int | None = None, points: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Every parameter and initial value (AXIS_NAMES -> array) of the grid points
    ``start <= point < stop`` (or of the flat indices ``points``), plus ``point``,
    their indices."""
    if points is None:
        stop = config.n_points if stop is None else stop
        point = np.arange(start, stop, dtype=np.int64)
    else:
        point = np.asarray(points, dtype=np.int64)
    index = np.unravel_index(point, config.shape)
    values: dict[str, np.ndarray] = {"point": point}
    for axis, axis_index in zip(config.axes, index, strict=True):
        values[axis.name] = np.asarray(axis.values, dtype=np.float64)[axis_index]
    for name in PARAMETER_NAMES + INITIAL_NAMES:
        if name not in values:
            values[name] = np.full(point.size, float(config.fixed[name]))
    return values


def batch_inputs(values: dict[str, np.ndarray]) -> tuple[Parameters, np.ndarray]:
    """The kernel's inputs from grid values: a Parameters batch and the (4, N) state."""
    params = Parameters.batch(**{name: values[name] for name in PARAMETER_NAMES})
    y0 = np.stack([values[name] for name in INITIAL_NAMES]).astype(np.float64)
    return params, np.ascontiguousarray(y0)


def chunk_ranges(n_points: int, chunk_size: int) -> list[tuple[int, int]]:
    """Half-open index ranges [start, stop) of at most ``chunk_size`` points."""
    return [(start, min(start + chunk_size, n_points)) for start in range(0, n_points, chunk_size)]
