"""Linear stability of the vertical position q = 0, for any model: eigenvalues,
labels, and the critical (flutter or divergence) load.

Every model linearises about q = 0 to (``Model.linear_matrices``, generated from its
Lagrangian)

    M0 q'' + C q' + S q = 0,   S = K + circulatory part (the follower force),

and its first-order Jacobian has the 2N eigenvalues s. Two kinds of points:

* damped (C != 0 at that point): s are the eigenvalues of the 2N x 2N Jacobian and
  q = 0 is stable iff the spectral abscissa max Re s is negative;
* undamped (C == 0): s^2 = -x with x the eigenvalues of A = M0^-1 S (the squared
  frequencies), so s = +-sqrt(-x) exactly; q = 0 is (marginally) stable iff every x
  is real and positive. Stability is lost either where two x merge into a complex
  pair (a Krein collision: flutter) or where an x passes through 0 (divergence).
  The x are computed once from A (N x N) and the real ones (|Im x| <= REAL_TOLERANCE
  |x|, LAPACK's rounding) made exactly real, so the abscissa of a stable undamped
  point is exactly 0, not a rounding error around it.

The critical load is the load at which q = 0 loses stability: scanning [0, lam_max],
every change of stability between neighbouring scan points brackets one, and
batched bisection on the stability predicate above (exact on both kinds of points)
narrows each bracket to float64 resolution. The kind of each change is read off the
eigenvalues on its unstable side: ``divergence`` when the most unstable eigenvalue
is real (a static loss of stability), ``flutter`` otherwise. ``stability_window``
gives the first stable interval [lam_stable, lam_cr): lam_stable = 0 where q = 0 is
stable unloaded; where it is not (self-weight gamma beyond the springs: divergence
at lam = 0), the follower force can restabilise it, and lam_stable is that load,
lam_cr the loss of stability above it. ``critical_load`` is (lam_cr, kind) of that
window; ``stable_intervals`` lists every stable interval. The closed forms of
model.md (the two-bar column) are tests of this, not the method.

The default lam_max scales with N^2: for the lumped chains the load that matters is
p = N^2 lam (Beck's column: p = 20.05), so lam_max = P_MAX / N^2 (60 for two links).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.models import Model, Parameters

#: Settings of the critical-load search (data, not literals in the code).
SEARCH = {
    "p_max": 240.0,  # largest N^2 lam scanned for the first loss of stability (lam_max = 60 for N = 2)
    "scan_points": 241,  # points of the bracketing scan on [0, lam_max]
    "bisections": 60,  # halvings of the bracket: far below float64 resolution
    "vanishing_zeta": 1e-2,  # largest modal damping ratio at the first level of the vanishing-damping sequence
    "richardson_levels": 4,  # damping s, s/2, s/4, ...; lam_cr is even in the damping scale
}
#: |spectral abscissa| / sqrt(c) below which an undamped system counts as neutral.
NEUTRAL_ABSCISSA = 1e-9
#: |Im x| / |x| at or below which a squared frequency x (or an eigenvalue s) counts as
#: real. Rounding leaves ~1e-16; just past a Krein collision |Im x| grows like the
#: square root of the load step, so the load error this tolerance allows is ~ its square.
REAL_TOLERANCE = 1e-10
#: Kinds of loss of stability reported by ``critical_load`` ("none": no critical load).
KINDS: tuple[str, ...] = ("flutter", "divergence", "none")


# ------------------------------------------------------------------ input validation


class ParameterError(ValueError):
    """A parameter value outside its model's range (non-finite, or beyond the bounds
    of its ``ParameterSpec``); the message is one line: the name, the value and the
    allowed values. A ValueError, so callers that map ValueError to a usage error
    (the CLI: exit 2) report it without a traceback."""


def check_parameters(model: Model, values: dict) -> None:
    """Raise ParameterError unless every value (scalar or array) of ``values`` that
    names a parameter of ``model`` is finite and admitted by its ``ParameterSpec``;
    other names are left to ``Model.batch`` (a TypeError)."""
    for name, value in values.items():
        if name not in model.parameter_names:
            continue
        spec = model.spec(name)
        try:
            flat = np.atleast_1d(np.asarray(value, dtype=np.float64)).ravel()
        except (TypeError, ValueError):
            raise ParameterError(f"{name} must be a number or an array of numbers; allowed: {spec.allowed()}") from None
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(flat)
            if spec.lower is not None:
                ok &= (flat >= spec.lower) if spec.lower_inclusive else (flat > spec.lower)
            if spec.upper is not None:
                ok &= (flat <= spec.upper) if spec.upper_inclusive else (flat < spec.upper)
        if not ok.all():
            bad = float(flat[~ok][0])
            raise ParameterError(f"{name} = {bad:g} is outside its range; allowed: {spec.allowed()}")


# ------------------------------------------------------------------ matrices and spectra


def rate_scale(model: Model, params: Parameters) -> np.ndarray:
    """The reference rate (n,), 1/s, that makes growth rates dimensionless: sqrt(c)
    for the shipped models (c = stiffness / inertia), 1 for a model without ``c``."""
    if "c" in model.parameter_names:
        return np.sqrt(params.c)
    return np.ones(len(params))


def jacobian(model: Model, params: Parameters) -> np.ndarray:
    """The (n, 2N, 2N) Jacobian of y' = F(y) at y = 0 (``Model.jacobian``)."""
    return model.jacobian(params)


def first_order(mass: np.ndarray, damping: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
    """The (n, 2N, 2N) first-order matrices J of M0 q'' + C q' + S q = 0 (state (q, q'));
    their eigenvalues are the exponents s of the linearised motion, in 1/s."""
    n, dof = mass.shape[0], mass.shape[1]
    jac = np.zeros((n, 2 * dof, 2 * dof))
    jac[:, :dof, dof:] = np.eye(dof)
    jac[:, dof:, :dof] = -np.linalg.solve(mass, stiffness)
    jac[:, dof:, dof:] = -np.linalg.solve(mass, damping)
    return jac


def undamped_points(model: Model, params: Parameters, damping: np.ndarray | None = None) -> np.ndarray:
    """Boolean (n,): the points whose damping matrix C vanishes identically."""
    if damping is None:
        damping = model.linear_matrices(params)[1]
    return ~np.any(damping != 0.0, axis=(1, 2))


def _squared_frequencies(mass: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
    """x (n, N), complex: the eigenvalues of M0^-1 S, exactly real where they are real
    to REAL_TOLERANCE."""
    x = np.linalg.eigvals(np.linalg.solve(mass, stiffness)).astype(np.complex128)
    real = np.abs(x.imag) <= REAL_TOLERANCE * np.abs(x)
    return np.where(real, x.real + 0j, x)


def squared_frequencies(model: Model, params: Parameters) -> np.ndarray:
    """The eigenvalues x (n, N) of M0^-1 S, (rad/s)^2, complex: the squared
    frequencies of the undamped problem (real and positive iff it is stable)."""
    mass, _, stiffness, _ = model.linear_matrices(params)
    return _squared_frequencies(mass, stiffness)


def _spectrum(model: Model, params: Parameters) -> tuple[np.ndarray, np.ndarray]:
    """(s (n, 2N) complex, undamped (n,) bool)."""
    mass, damping, stiffness, _ = model.linear_matrices(params)
    undamped = undamped_points(model, params, damping)
    n, dof = len(params), model.n_dof
    s = np.empty((n, 2 * dof), dtype=np.complex128)
    damped = ~undamped
    if damped.any():
        s[damped] = np.linalg.eigvals(first_order(mass[damped], damping[damped], stiffness[damped]))
    if undamped.any():
        root = np.sqrt(-_squared_frequencies(mass[undamped], stiffness[undamped]))
        s[undamped] = np.concatenate([root, -root], axis=1)
    return s, undamped


def eigenvalues(model: Model, params: Parameters) -> np.ndarray:
    """Eigenvalues s (n, 2N) of the linearisation at q = 0, complex, 1/s (at undamped
    points +-sqrt(-x) from the squared frequencies, see the module docstring)."""
    return _spectrum(model, params)[0]


def spectral_abscissa(model: Model, params: Parameters, s: np.ndarray | None = None) -> np.ndarray:
    """Largest real part of the eigenvalues (n,), 1/s: the linear growth rate.
    ``s``: the eigenvalues when the caller has them already."""
    return (eigenvalues(model, params) if s is None else s).real.max(axis=1)


def _kind_of(s: np.ndarray) -> np.ndarray:
    """'divergence' where the most unstable eigenvalue of each row is real, else 'flutter'."""
    if s.shape[0] == 0:
        return np.empty(0, dtype="<U10")
    top = s[np.arange(s.shape[0]), np.argmax(s.real, axis=1)]
    real = np.abs(top.imag) <= REAL_TOLERANCE * np.abs(top)
    return np.where(real, "divergence", "flutter")


def linear_label(
    model: Model,
    params: Parameters,
    abscissa: np.ndarray | None = None,
    s: np.ndarray | None = None,
) -> np.ndarray:
    """Per point: 'stable' (damped, abscissa < 0), 'neutral' (undamped: C = 0 and
    every eigenvalue on the imaginary axis), 'divergence' (unstable, the most
    unstable eigenvalue real: a static loss of stability) or 'flutter' (unstable, an
    oscillation grows). ``abscissa`` / ``s``: the spectral abscissa / eigenvalues
    when the caller has them already (eigenvalues are then computed only for the
    unstable points, to tell the two kinds apart)."""
    undamped = undamped_points(model, params)
    if abscissa is None:
        s = eigenvalues(model, params) if s is None else s
        abscissa = spectral_abscissa(model, params, s)
    abscissa = np.asarray(abscissa, dtype=np.float64)
    neutral = undamped & (np.abs(abscissa) <= NEUTRAL_ABSCISSA * rate_scale(model, params))
    stable = ~undamped & (abscissa < 0)
    labels = np.where(neutral, "neutral", np.where(stable, "stable", "flutter")).astype("<U10")
    unstable = ~neutral & ~stable
    if unstable.any():
        rows = s[unstable] if s is not None else eigenvalues(model, params.take(unstable))
        labels[unstable] = _kind_of(rows)
    return labels


def stability_margin(model: Model, params: Parameters) -> np.ndarray:
    """Positive where q = 0 is (at least marginally) stable, negative where it is not,
    continuous in the parameters (dimensionless).

    Damped points: minus the spectral abscissa / sqrt(c). Undamped points: with the
    squared frequencies x / c, the smallest of: every real x, every (x_i - x_j)^2
    over pairs of real ones, and -(2 Im x)^2 over the complex ones. For two degrees
    of freedom that is min(tr, det, tr^2 - 4 det)-like: (x_1 - x_2)^2 is the
    discriminant, and it turns negative, as -(x - conj x)^2 = -(2 Im x)^2, at the
    Krein collision; an x through 0 is divergence. (A semisimple double frequency
    gives 0 without a loss of stability; the load search uses the exact predicate,
    not this margin.)
    """
    mass, damping, stiffness, _ = model.linear_matrices(params)
    undamped = undamped_points(model, params, damping)
    scale = rate_scale(model, params)
    margin = np.empty(len(params))
    damped = ~undamped
    if damped.any():
        s = np.linalg.eigvals(first_order(mass[damped], damping[damped], stiffness[damped]))
        margin[damped] = -s.real.max(axis=1) / scale[damped]
    if undamped.any():
        x = _squared_frequencies(mass[undamped], stiffness[undamped]) / (scale[undamped, None] ** 2)
        real = x.imag == 0
        big = np.inf
        values = np.where(real, x.real, -4.0 * x.imag**2)
        pair = (x.real[:, :, None] - x.real[:, None, :]) ** 2
        both = real[:, :, None] & real[:, None, :]
        off_diagonal = ~np.eye(x.shape[1], dtype=bool)[None]
        pair = np.where(both & off_diagonal, pair, big)
        margin[undamped] = np.minimum(values.min(axis=1), pair.reshape(len(x), -1).min(axis=1))
    return margin


def _is_stable(model: Model, params: Parameters) -> tuple[np.ndarray, np.ndarray]:
    """(stable (n,) bool, s): the exact predicate of the load search."""
    s, undamped = _spectrum(model, params)
    abscissa = s.real.max(axis=1)
    return np.where(undamped, abscissa <= 0.0, abscissa < 0.0), s


# ------------------------------------------------------------------ critical load


def default_lam_max(model: Model) -> float:
    """The default end of the load scan: P_MAX / N^2 (the load p = N^2 lam of the
    lumped chains is what stays of order one as N grows; 60 for two links)."""
    return SEARCH["p_max"] / model.n_dof**2


def _base(model: Model, fixed: dict) -> Parameters:
    if "lam" in fixed:
        raise TypeError("the load lam is what is searched for; do not fix it")
    check_parameters(model, fixed)
    return model.batch(lam=0.0, **fixed)


@dataclass(frozen=True)
class StabilityWindow:
    """The first interval of loads lam_stable <= lam < lam_cr in [0, lam_max] on which
    q = 0 is stable, per point (arrays (n,)), and how it is unstable on either side.

    * ``lam_stable``: where that interval starts: 0 where q = 0 is stable at lam = 0;
      otherwise the load at which it becomes stable (restabilisation: the follower
      force, pointing along the bar, can stiffen a column that its own weight buckles);
      NaN where it is stable nowhere in [0, lam_max].
    * ``below``: how q = 0 is unstable for lam < lam_stable (the most unstable
      eigenvalue just below it): 'divergence' or 'flutter'; 'none' where it is stable
      at lam = 0 (nothing below); the kind at lam = 0 where it is never stable.
    * ``lam_cr``: where that interval ends, the load at which q = 0 loses stability
      (the critical load); NaN where it stays stable up to lam_max or is never stable.
    * ``kind``: how it is lost there: 'flutter' or 'divergence' ('none' where lam_cr is NaN).
    """

    lam_stable: np.ndarray
    below: np.ndarray
    lam_cr: np.ndarray
    kind: np.ndarray


def _transitions(
    model: Model, base: Parameters, lam_max: float, keep: int | None = None
) -> tuple[np.ndarray, list[list[tuple]]]:
    """(stable at lam = 0 (n,) bool, per point the list of its changes of stability on
    [0, lam_max] in increasing lam: (lam, becomes_stable, kind of the unstable side);
    only the first ``keep`` of each point when given).

    Each change is bracketed by neighbouring points of the scan with different
    stability and narrowed by batched bisection on the exact predicate; the kind is
    read off the eigenvalues at the bracket's end on the unstable side."""
    n = len(base)
    scan = np.linspace(0.0, lam_max, int(SEARCH["scan_points"]))
    values = base.as_dict()
    tiled = model.batch(**{k: np.repeat(v, scan.size) for k, v in values.items() if k != "lam"}, lam=np.tile(scan, n))
    stable = _is_stable(model, tiled)[0].reshape(n, scan.size)
    rows, cols = np.nonzero(stable[:, 1:] != stable[:, :-1])  # row-major: by point, then by lam
    if keep is not None and rows.size:
        rank = np.arange(rows.size) - np.searchsorted(rows, rows)  # position within its point
        rows, cols = rows[rank < keep], cols[rank < keep]
    changes: list[list[tuple]] = [[] for _ in range(n)]
    if not rows.size:
        return stable[:, 0], changes
    points = base.take(rows)
    was_stable = stable[rows, cols]
    lower, upper = scan[cols].copy(), scan[cols + 1].copy()
    for _ in range(int(SEARCH["bisections"])):
        middle = 0.5 * (lower + upper)
        same = _is_stable(model, points.with_values(lam=middle))[0] == was_stable
        lower = np.where(same, middle, lower)
        upper = np.where(same, upper, middle)
    kind = _kind_of(_is_stable(model, points.with_values(lam=np.where(was_stable, upper, lower)))[1])
    for row, lam, stable_below, how in zip(rows, 0.5 * (lower + upper), was_stable, kind, strict=True):
        changes[row].append((float(lam), not bool(stable_below), str(how)))
    return stable[:, 0], changes


def _checked_lam_max(model: Model, lam_max: float | None) -> float:
    lam_max = default_lam_max(model) if lam_max is None else float(lam_max)
    if not (math.isfinite(lam_max) and 0.0 < lam_max and model.spec("lam").admits(lam_max)):
        raise ParameterError(f"lam_max = {lam_max:g} is outside its range; allowed: a finite number > 0 within lam's "
                             f"range ({model.spec('lam').allowed()})")  # fmt: skip
    return lam_max


def stability_window(model: Model, lam_max: float | None = None, **fixed: float | np.ndarray) -> StabilityWindow:
    """The first stable interval of lam in [0, lam_max] per point (broadcast over the
    ``fixed`` parameter values, any of the model's parameters but lam; see
    ``StabilityWindow``). An interval (stable or unstable) narrower than the scan
    step lam_max / (scan_points - 1) can be missed."""
    base = _base(model, fixed)
    lam_max = _checked_lam_max(model, lam_max)
    stable_at_0, changes = _transitions(model, base, lam_max, keep=2)  # the window's ends at most
    n = len(base)
    lam_stable = np.where(stable_at_0, 0.0, np.nan)
    lam_cr = np.full(n, np.nan)
    kind = np.full(n, "none", dtype="<U10")
    below = np.full(n, "none", dtype="<U10")
    unstable_at_0 = np.flatnonzero(~stable_at_0)
    if unstable_at_0.size:
        _, s0 = _is_stable(model, base.take(unstable_at_0))
        below[unstable_at_0] = _kind_of(s0)
    for i, row in enumerate(changes):
        if not stable_at_0[i]:
            if not row:
                continue
            lam_stable[i], _, below[i] = row[0]
            row = row[1:]
        if row:
            lam_cr[i], _, kind[i] = row[0]
    return StabilityWindow(lam_stable, below, lam_cr, kind)


def stable_intervals(
    model: Model, lam_max: float | None = None, **fixed: float | np.ndarray
) -> list[list[tuple[float, float]]]:
    """Per point (broadcast over ``fixed``), every interval (start, end) of lam in
    [0, lam_max] on which q = 0 is stable, in increasing lam; end = NaN where it stays
    stable up to lam_max. Same scan and bisection as ``stability_window``."""
    base = _base(model, fixed)
    stable_at_0, changes = _transitions(model, base, _checked_lam_max(model, lam_max))
    out = []
    for at_0, row in zip(stable_at_0, changes, strict=True):
        starts = ([0.0] if at_0 else []) + [lam for lam, becomes, _ in row if becomes]
        ends = [lam for lam, becomes, _ in row if not becomes]
        out.append([(a, ends[k] if k < len(ends) else math.nan) for k, a in enumerate(starts)])
    return out


def critical_load(
    model: Model, lam_max: float | None = None, **fixed: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(lam_cr, kind): the load at which q = 0 loses stability, per point (broadcast
    over the ``fixed`` parameter values, any of the model's parameters but lam), and
    how: 'flutter' or 'divergence' ('none' where lam_cr is NaN). The end of the first
    stable interval of ``stability_window``: where q = 0 is stable at lam = 0, the
    smallest lam > 0 at which it loses stability; where it is not (gravity beyond the
    springs: divergence), the loss above the load that restabilises it.

    NaN where q = 0 is stable nowhere in [0, lam_max] or stays stable up to
    ``lam_max`` (default ``default_lam_max``; e.g. the chain of one link, on which
    the follower force does no work). An unstable window narrower than the scan step
    lam_max / (scan_points - 1) can be missed.
    """
    window = stability_window(model, lam_max, **fixed)
    return window.lam_cr, window.kind


def flutter_load(model: Model, lam_max: float | None = None, **fixed: float | np.ndarray) -> np.ndarray:
    """The critical load lam_cr (n,) of ``critical_load`` (flutter or divergence,
    whichever comes first; ``critical_load`` tells which)."""
    return critical_load(model, lam_max, **fixed)[0]


# ------------------------------------------------------------------ vanishing damping


def damping_names(model: Model) -> tuple[str, ...]:
    """The model's damping parameters (``ParameterSpec.damping``)."""
    return tuple(spec.name for spec in model.parameters if spec.damping)


def _direction(model: Model, fixed: dict) -> tuple[dict, dict]:
    """(the damping direction by name, the other fixed values). The direction
    defaults to mu = 1 and every other damping parameter 0; given values replace
    those defaults component by component."""
    names = damping_names(model)
    if not names:
        raise ValueError(f"model {model.key} has no damping parameter")
    lead = "mu" if "mu" in names else names[0]
    default = {name: (1.0 if name == lead else 0.0) for name in names}
    direction = {name: fixed.get(name, default[name]) for name in names}
    others = {k: v for k, v in fixed.items() if k not in names}
    return direction, others


def _first_damping_scale(model: Model, direction: Parameters) -> np.ndarray:
    """The first damping scale of the vanishing sequence per point (``direction``: the
    points at lam = 0 with the damping parameters set to the direction): the one at
    which the largest modal damping ratio of the unloaded, undamped modes is
    SEARCH['vanishing_zeta'] (first-order perturbation: zeta_i = phi_i^T C phi_i /
    (2 w_i) for M0-normalised modes phi_i). Where q = 0 is not stable at lam = 0 (no
    modes to measure) it is that ratio times sqrt(c)."""
    mass, damping, _, stiffness = model.linear_matrices(direction)
    target = float(SEARCH["vanishing_zeta"])
    first = target * rate_scale(model, direction)
    try:
        chol = np.linalg.cholesky(mass)
    except np.linalg.LinAlgError:
        return first
    inv = np.linalg.inv(chol)
    sym = inv @ stiffness @ np.swapaxes(inv, 1, 2)
    x, u = np.linalg.eigh(0.5 * (sym + np.swapaxes(sym, 1, 2)))
    phi = np.swapaxes(inv, 1, 2) @ u  # columns M0-orthonormal
    modal = np.einsum("nji,njk,nki->ni", phi, damping, phi)
    ok = np.all(x > 0, axis=1)
    zeta = np.where(ok[:, None], np.abs(modal) / (2.0 * np.sqrt(np.where(x > 0, x, 1.0))), 0.0)
    largest = zeta.max(axis=1)
    good = ok & (largest > 0)
    first[good] = target / largest[good]
    return first


def vanishing_damping_estimate(model: Model, **fixed: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lam_0, error): lam_0 = lim_{s -> 0+} lam_cr(s d), the critical load as the
    damping vanishes along the direction d (every damping parameter of the model,
    ``damping_names``, scaled together: default mu = 1, the others 0; see
    ``_direction``), with an error estimate (the change of the last Richardson step).

    Computed as the limit of lam_cr along s_k = s_0 2^-k (s_0 from the modal damping
    ratios, ``_first_damping_scale``) by Richardson extrapolation in s^2: lam_cr is
    even in s (s -> -s with the eigenvalue -> -eigenvalue leaves the characteristic
    polynomial det(M0 e^2 + s C_d e + S) unchanged). It differs from the undamped load
    (Ziegler's paradox) and depends on the direction d (the damping distribution).
    """
    direction, others = _direction(model, dict(fixed))
    base = _base(model, {**others, **direction})
    if np.any(sum(np.abs(getattr(base, name)) for name in direction) == 0):
        raise ValueError("the damping direction must not be zero")
    s0 = _first_damping_scale(model, base)
    levels = int(SEARCH["richardson_levels"])
    values = {k: v for k, v in base.as_dict().items() if k not in direction and k != "lam"}
    table = []
    for k in range(levels):
        scale = s0 * 0.5**k
        damped = {name: getattr(base, name) * scale for name in direction}
        table.append(flutter_load(model, **values, **damped))
    estimates = [table[-1]]
    for order in range(1, levels):
        factor = 4.0**order
        table = [(factor * fine - coarse) / (factor - 1.0) for coarse, fine in zip(table[:-1], table[1:], strict=True)]
        estimates.append(table[-1])
    return estimates[-1], np.abs(estimates[-1] - estimates[-2])


def vanishing_damping_load(model: Model, **fixed: float | np.ndarray) -> np.ndarray:
    """lam_0 (n,) of ``vanishing_damping_estimate``."""
    return vanishing_damping_estimate(model, **fixed)[0]


def natural_frequencies(model: Model, params: Parameters) -> np.ndarray:
    """|s| of the linear eigenvalues (n, 2N), rad/s: used to choose time steps."""
    return np.abs(eigenvalues(model, params))
