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

``solve_quadratic`` is its counterpart for the cubic chain, whose truncated
M_ij = M0_ij (1 - (q_i - q_j)^2 / 2) is no cosine product but, below the diagonal, a
sum of three products U_i . V_j (diagonal-plus-semiseparable of rank 3): its LDL^T is
computed from the generators in O(N) (see its docstring), with the dense solve's
pivot test.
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


def checked_reciprocal(pivot, floor):
    """1 / pivot where pivot > floor, else NaN (NaN pivots or floors included): an
    elimination pivot of a mass matrix that must stay safely positive definite
    (``solve_quadratic``). Scalars or arrays; no division by zero is done."""
    pivot = np.asarray(pivot, dtype=np.float64)
    above = pivot > np.asarray(floor, dtype=np.float64)
    return np.divide(1.0, pivot, out=np.full(np.broadcast(pivot, above).shape, np.nan), where=above)


def solve_quadratic(diagonal: list, rows: list, floors: list, q: list, forcing: list, reciprocal=checked_reciprocal):
    """a with M(q) a = F in O(N), for M_ij(q) = M0_ij (1 - (q_i - q_j)^2 / 2) (the cubic
    chain's mass matrix, the second-order truncation of M0_ij cos(q_i - q_j)) with M0's
    lower triangle constant along its rows: M0_ij = r_i for i > j (``rows``: r_1 ..
    r_N-1, the lumped column's masses at and above joint i), M0_ii = ``diagonal``.

    M depends on the angle differences only, so the generators are taken at
    x_i = q_i - q_1 (exact; at the raw angles 1 - h_i - h_j + q_i q_j cancels: 1e-10
    relative error at a common angle of 30 rad, review 57). Below the diagonal
    M_ij = r_i (1 - h_i - h_j + x_i x_j) = U_i . V_j with h = x^2 / 2,
    U_i = r_i (1, h_i, x_i), V_j = (1 - h_j, -1, x_j): M is diagonal-plus-semiseparable
    of rank 3, and its LDL^T factorisation has L_ij = U_i . W_j (i > j) with
    W_j = (V_j - P_j U_j) / d_j, the pivots d_i = M_ii - U_i . P_i U_i and
    P_i+1 = P_i + d_i W_i W_i^T (3 x 3): 71 N - 108 operations, M (O(N^2)) never
    formed, no pivoting (M is symmetric positive definite wherever the model is valid;
    the pivots are those of the dense LDL^T in exact arithmetic). Each pivot must
    exceed its ``floors`` entry (MASS_PIVOT_FLOOR x the same pivot of M0, per run; NaN
    where M0 is not positive definite), else ``reciprocal`` gives NaN and every
    acceleration is NaN (an escape), as in the dense solve: its second test, a pivot
    above MASS_PIVOT_FLOOR x its diagonal entry M_ii = M0_ii, admits nothing more,
    since a pivot of M0 never exceeds M0's diagonal entry. Lists of per-lane values
    (floats, arrays, or anything with + - * /; ``reciprocal(pivot, floor)`` the only
    other operation)."""
    n = len(forcing)
    x = [None] + [q[i] - q[0] for i in range(1, n)]  # None: an exact zero (_times, _plus)
    p = [[None] * 3 for _ in range(3)]  # P (symmetric: p[a][b] for a <= b)
    s = [None] * 3  # sum_k<i W_k y_k (forward substitution)
    across, factors, inverse_pivots, y = [], [], [], []
    for i in range(n):
        if i == 0:  # x_1 = 0: U_1 is never used (nothing lies above row 1's diagonal)
            u, g, pivot = (None, None, None), (1.0, -1.0, None), diagonal[0]
        else:
            h = 0.5 * (x[i] * x[i])
            u = (rows[i - 1], rows[i - 1] * h, rows[i - 1] * x[i])  # U_i
            w = [_dot([p[min(a, b)][max(a, b)] for b in range(3)], u) for a in range(3)]  # P U_i
            pivot = _minus(diagonal[i], _dot(u, w))
            g = (_minus(1.0 - h, w[0]), _minus(-1.0, w[1]), _minus(x[i], w[2]))  # V_i - P U_i
        y_i = _minus(forcing[i], _dot(u, s))
        inverse = reciprocal(pivot, floors[i])
        k = [_times(g[a], inverse) for a in range(3)]  # W_i
        if i < n - 1:
            for a in range(3):
                for b in range(a, 3):
                    p[a][b] = _plus(p[a][b], _times(g[a], k[b]))
                s[a] = _plus(s[a], _times(k[a], y_i))
        across.append(u)
        factors.append(k)
        inverse_pivots.append(inverse)
        y.append(y_i)
    out = [None] * n
    t = [None] * 3  # sum_k>i U_k a_k (back substitution)
    for i in range(n - 1, -1, -1):
        value = _minus(y[i] * inverse_pivots[i], _dot(factors[i], t))
        out[i] = value
        if i > 0:
            t = [_plus(t[a], _times(across[i][a], value)) for a in range(3)]
    return out


def _times(a, b):
    """a b, where None is an exact zero and a float 1 or -1 costs no product."""
    if a is None or b is None:
        return None
    for one, other in ((a, b), (b, a)):
        if isinstance(one, float) and one in (1.0, -1.0):
            return other if one == 1.0 else -other
    return a * b


def _plus(a, b):
    """a + b, where None is an exact zero."""
    return b if a is None else a if b is None else a + b


def _minus(a, b):
    """a - b, where None is an exact zero."""
    return a if b is None else -b if a is None else a - b


def _dot(a, b):
    """sum_k a_k b_k, skipping exact zeros (None if every term is one)."""
    total = None
    for left, right in zip(a, b, strict=True):
        total = _plus(total, _times(left, right))
    return total
