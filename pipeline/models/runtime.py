"""Array helpers that the generated numpy modules call (no physics here).

``solve_cosine`` is the O(N) solve of M a = F for the mass matrices of the chain's
structure, M_ij(q) = M0_ij cos(q_i - q_j) with M0^-1 = alpha tridiagonal (the exact
chain: M = C M0 C + S M0 S, C = diag(cos q), S = diag(sin q), M0 = P diag(m) P^T with
P the upper triangle of ones). With g = (I (x) M0) [C; S] a, M a = F reads
C g_c + S g_s = F, alpha g_c = C a, alpha g_s = S a; in the components (F_i, n_i) of
g_i along and across link i this is the symmetric positive definite tridiagonal system

    sum_j alpha_ij cos(q_i - q_j) n_j = sum_j alpha_ij sin(q_i - q_j) F_j,
    a_i = sum_j alpha_ij (cos(q_i - q_j) F_j + sin(q_i - q_j) n_j),

29 N - 27 operations, and M (O(N^2)) is never formed. alpha's entries are per-run
constants printed by ``pipeline.models.codegen`` from alpha's closed form (never a
numerical inversion of M0), over ``positive_reciprocals`` of K = D M0 D^T's pivots
(NaN for every entry where M0 is not positive definite, so NaN accelerations).
T is positive definite for every state when M0 is. Written on lists of per-lane
values, so that the same code runs on numpy arrays (a batch), on counting floats
(``pipeline.bench_flops``) and on the tracer that prints it as numba lane code
(``pipeline.models.codegen``).
"""

from __future__ import annotations

import numpy as np


def full(value, size: tuple[int, ...]) -> np.ndarray:
    """``value`` (a scalar or an array) as a float64 array of shape ``size``: a
    generated expression that does not depend on the state is a scalar."""
    array = np.asarray(value, dtype=np.float64)
    return array if array.shape == size else np.broadcast_to(array, size)


def solve_batch(
    upper: list,
    forcing: list[np.ndarray],
    n: int,
    size: tuple[int, ...],
    pivot_floors: list | None = None,
    relative_floor: float = 0.0,
) -> list[np.ndarray]:
    """Solve M a = F per trajectory for the symmetric M given by its upper triangle
    (row by row); returns the n rows of a, each of shape ``size``. A trajectory
    whose M has an LDL^T pivot k at or below both ``pivot_floors[k]`` (scalars or
    arrays of shape ``size``; default 0) and ``relative_floor`` x its diagonal entry
    (M is not safely positive definite, outside the model's validity), or a NaN
    floor, gets NaN."""
    mass = symmetric(upper, n, size)
    floors = np.zeros(size + (n,))
    for k, floor in enumerate(pivot_floors or ()):
        floors[..., k] = floor
    valid = _pivots_above(mass, floors, relative_floor)
    rhs = np.stack([full(f, size) for f in forcing], axis=-1)[..., None]
    safe = np.where(valid[..., None, None], mass, np.eye(n))
    solution = np.where(valid[..., None], np.linalg.solve(safe, rhs)[..., 0], np.nan)
    return [solution[..., i] for i in range(n)]


def symmetric(upper: list, n: int, size: tuple[int, ...]) -> np.ndarray:
    """The symmetric (size..., n, n) matrices whose upper triangles are ``upper`` (row
    by row; scalars or arrays broadcasting to ``size``)."""
    matrix = np.empty(size + (n, n))
    k = 0
    for i in range(n):
        for j in range(i, n):
            matrix[..., i, j] = matrix[..., j, i] = upper[k]
            k += 1
    return matrix


def _pivots_above(mass: np.ndarray, floors: np.ndarray, relative_floor: float = 0.0) -> np.ndarray:
    """Whether every LDL^T pivot k of each M (..., n, n) exceeds floors[..., k] or,
    with a positive floor, relative_floor x its diagonal entry (the pivots are the
    squared diagonal of the Cholesky factor; NaN entries or floors fail)."""
    finite = np.isfinite(mass).all(axis=(-2, -1))
    clean = np.where(finite[..., None, None], mass, np.eye(mass.shape[-1]))
    try:
        pivots = np.diagonal(np.linalg.cholesky(clean), axis1=-2, axis2=-1) ** 2
        ok = np.ones(finite.shape, dtype=bool)
    except np.linalg.LinAlgError:  # some M not positive definite: one at a time
        flat = clean.reshape(-1, *clean.shape[-2:])
        ok = np.zeros(flat.shape[0], dtype=bool)
        pivots = np.zeros(flat.shape[:2])
        for index, matrix in enumerate(flat):
            try:
                pivots[index] = np.diagonal(np.linalg.cholesky(matrix)) ** 2
                ok[index] = True
            except np.linalg.LinAlgError:
                pass
        ok, pivots = ok.reshape(finite.shape), pivots.reshape(finite.shape + pivots.shape[-1:])
    diagonal = np.diagonal(clean, axis1=-2, axis2=-1)
    above = (pivots > floors) | ((floors > 0.0) & (pivots > relative_floor * diagonal))
    return finite & ok & above.all(axis=-1)


def rest_pivot_floors(upper: list, n: int, floor: float) -> list:
    """``floor`` x each LDL^T pivot of the rest mass matrices M0 given by their upper
    triangles (row by row; scalars or arrays): the dense solve's per-run pivot floors.
    NaN for every pivot of an M0 that is not positive definite (no state of that run
    then solves)."""
    entries = np.broadcast_arrays(*[np.asarray(value, dtype=np.float64) for value in upper])
    shape = entries[0].shape
    rest = symmetric(entries, n, shape)
    valid = _pivots_above(rest, np.zeros(shape + (n,)))
    safe = np.where(valid[..., None, None], rest, np.eye(n))
    pivots = np.diagonal(np.linalg.cholesky(safe), axis1=-2, axis2=-1) ** 2
    floors = np.where(valid[..., None], floor * pivots, np.nan)
    return [floors[..., k] for k in range(n)]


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


def positive_reciprocals(values: list, checks: list) -> list[np.ndarray]:
    """1 / value for each of ``values`` (scalars or arrays, broadcast together), NaN
    for all of them wherever any value or any of ``checks`` is not > 0 (NaN included):
    the reciprocals of the pivots of a matrix that must be positive definite, no
    division by zero done."""
    entries = np.broadcast_arrays(*[np.asarray(value, dtype=np.float64) for value in (*values, *checks)])
    valid = np.logical_and.reduce([entry > 0.0 for entry in entries])
    return [np.divide(1.0, entry, out=np.full(entry.shape, np.nan), where=valid) for entry in entries[: len(values)]]


def solve_cosine(diagonal: list, upper: list, cos_q: list, sin_q: list, forcing: list) -> list:
    """a with M(q) a = F for M_ij = M0_ij cos(q_i - q_j), alpha = M0^-1 tridiagonal
    (``diagonal`` alpha_ii, ``upper`` alpha_i,i+1), from cos q_i, sin q_i and F_i: lists
    of per-lane values (floats, arrays, or anything with + - * /). See the module
    docstring; T's pivots are those of a positive definite matrix for every state."""
    n = len(forcing)
    # cos and sin of the neighbours' angle differences q_i - q_i+1 (angle-sum formulas).
    c = [cos_q[i] * cos_q[i + 1] + sin_q[i] * sin_q[i + 1] for i in range(n - 1)]
    s = [sin_q[i] * cos_q[i + 1] - cos_q[i] * sin_q[i + 1] for i in range(n - 1)]
    off = [upper[i] * c[i] for i in range(n - 1)]  # T_i,i+1 = alpha_i,i+1 cos(q_i - q_i+1)
    weighted = [upper[i] * s[i] for i in range(n - 1)]  # alpha_i,i+1 sin(q_i - q_i+1)
    rhs = [weighted[0] * forcing[1]]  # (n >= 2)
    rhs += [weighted[i] * forcing[i + 1] - weighted[i - 1] * forcing[i - 1] for i in range(1, n - 1)]
    rhs.append(-(weighted[n - 2] * forcing[n - 2]))
    # T n = rhs: LDL^T of the symmetric tridiagonal T, forward substitution fused.
    inverse_pivot = [1.0 / diagonal[0]]
    factor, y = [], [rhs[0]]
    for i in range(1, n):
        ratio = off[i - 1] * inverse_pivot[i - 1]
        factor.append(ratio)
        inverse_pivot.append(1.0 / (diagonal[i] - ratio * off[i - 1]))
        y.append(rhs[i] - ratio * y[i - 1])
    across = [None] * n
    across[n - 1] = y[n - 1] * inverse_pivot[n - 1]
    for i in range(n - 2, -1, -1):
        across[i] = y[i] * inverse_pivot[i] - factor[i] * across[i + 1]
    out = []
    for i in range(n):
        value = diagonal[i] * forcing[i]
        if i < n - 1:
            value = value + off[i] * forcing[i + 1] + weighted[i] * across[i + 1]
        if i > 0:
            value = value + off[i - 1] * forcing[i - 1] - weighted[i - 1] * across[i - 1]
        out.append(value)
    return out
