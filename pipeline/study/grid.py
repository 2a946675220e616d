"""The parameter grid of a sweep: the Cartesian product of its axes, in C order
(the last axis varies fastest), and its cutting into chunks.

Points are made from the config and an index range only, so a chunk sent to a
worker (or a Dask cluster) carries nothing but the config and two integers. The
names are the model's (``config.model.resolve()``): its parameters, then its
initial values q1_0..qN_0, v1_0..vN_0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.models import Model, Parameters
from pipeline.study.config import SweepConfig, axis_names


def grid_values(
    config: SweepConfig, start: int = 0, stop: int | None = None, points: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Every parameter and initial value of the model (axis name -> array) at the grid
    points ``start <= point < stop`` (or at the flat indices ``points``), plus
    ``point``, their indices."""
    if points is None:
        stop = config.n_points if stop is None else stop
        point = np.arange(start, stop, dtype=np.int64)
    else:
        point = np.asarray(points, dtype=np.int64)
    index = np.unravel_index(point, config.shape)
    values: dict[str, np.ndarray] = {"point": point}
    for axis, axis_index in zip(config.axes, index, strict=True):
        values[axis.name] = np.asarray(axis.values, dtype=np.float64)[axis_index]
    for name in axis_names(config.model.resolve()):
        if name not in values:
            values[name] = np.full(point.size, float(config.fixed[name]))
    return values


def batch_inputs(model: Model, values: dict[str, np.ndarray]) -> tuple[Parameters, np.ndarray]:
    """The kernel's inputs from grid values: a Parameters batch of ``model`` and the
    (2N, n) initial state (rows q1..qN, v1..vN)."""
    params = model.batch(**{name: values[name] for name in model.parameter_names})
    y0 = np.stack([np.asarray(values[name], dtype=np.float64) for name in model.initial_names])
    return params, np.ascontiguousarray(y0)


def chunk_ranges(n_points: int, chunk_size: int) -> list[tuple[int, int]]:
    """Half-open index ranges [start, stop) of at most ``chunk_size`` points."""
    return [(start, min(start + chunk_size, n_points)) for start in range(0, n_points, chunk_size)]


@dataclass(frozen=True)
class Chunk:
    """A named batch of grid points; the name is its cache file's stem."""

    name: str
    points: np.ndarray


def grid_chunks(n_points: int, chunk_size: int, prefix: str = "chunk") -> list[Chunk]:
    """The grid (or a list of its points) cut into chunks of at most ``chunk_size``."""
    return [
        Chunk(f"{prefix}-{a:010d}-{b:010d}", np.arange(a, b, dtype=np.int64))
        for a, b in chunk_ranges(n_points, chunk_size)
    ]
