"""Array helpers that the generated numpy modules call (no physics here)."""

from __future__ import annotations

import numpy as np


def full(value, size: tuple[int, ...]) -> np.ndarray:
    """``value`` (a scalar or an array) as a float64 array of shape ``size``: a
    generated expression that does not depend on the state is a scalar."""
    array = np.asarray(value, dtype=np.float64)
    return array if array.shape == size else np.broadcast_to(array, size)


def solve_batch(upper: list, forcing: list[np.ndarray], n: int, size: tuple[int, ...]) -> list[np.ndarray]:
    """Solve M a = F per trajectory for the symmetric M given by its upper triangle
    (row by row); returns the n rows of a, each of shape ``size``."""
    mass = np.empty(size + (n, n))
    k = 0
    for i in range(n):
        for j in range(i, n):
            mass[..., i, j] = mass[..., j, i] = upper[k]
            k += 1
    rhs = np.stack([full(f, size) for f in forcing], axis=-1)[..., None]
    solution = np.linalg.solve(mass, rhs)[..., 0]
    return [solution[..., i] for i in range(n)]


def matrices(values: list, n: int, size: int) -> tuple[np.ndarray, ...]:
    """Consecutive n x n blocks of ``values`` (row-major scalars or (size,) arrays)
    as (size, n, n) arrays."""
    blocks = []
    for b in range(len(values) // (n * n)):
        block = np.empty((size, n, n))
        for i in range(n):
            for j in range(n):
                block[:, i, j] = values[b * n * n + i * n + j]
        blocks.append(block)
    return tuple(blocks)
