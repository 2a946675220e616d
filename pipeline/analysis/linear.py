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

The critical load is the load at which q = 0 loses stability. S is affine in lam, so
the loads where an eigenvalue can reach the imaginary axis are the real roots of
small pencils (``_candidate_loads_of``): det S = 0 (s = 0), the bialternate sum
2 A (.) I singular (s = +-i omega, damped points) and (2 W (.) I)^2 - 4 W (.) W
singular (a Krein collision of squared frequencies, undamped points). Those loads and
the points of a scan of [0, lam_max] cut it into sub-intervals of constant stability,
decided by the stability predicate above (exact on both kinds of points) at their
midpoints; every change is confirmed at its breakpoint and narrowed to float64
resolution by batched bisection (``_transitions``), so a stable or unstable interval
narrower than the scan step is not missed (up to CANDIDATES['max_dof'] links; above,
only det S = 0 is a candidate and the scan finds the rest). The kind of each change
is read off the eigenvalues on its unstable side: ``divergence`` when the most
unstable eigenvalue is real (a static loss of stability), ``flutter`` otherwise. ``stability_window``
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
#: Settings of the exact candidate breakpoints (``_candidate_loads``), in units of
#: t = lam / lam_max unless said otherwise.
CANDIDATES = {
    # Largest N given the Hopf / Krein pencils (N (2N - 1), N (N - 1) rows); above it only
    # the N x N det S pencil and the scan. QZ per point, one core (2026-12-15, shared
    # machine): 0.6 ms at 45 rows (N = 5), 1.8 ms at 66 (N = 6), 13 ms at 91 (N = 7),
    # 73 ms at 120 (N = 8: a 200-point critical_load 4.7x the scan-only one).
    "max_dof": 6,
    "imaginary": 1e-6,  # |Im t| at or below which a root of a real pencil counts as real (a double root: ~ sqrt(eps))
    "affine": 1e-9,  # |S(lam) - S0 - lam S1| / |S| (and the change of M0, C) below which S counts as affine in lam
    "probe": 0.381966011250105,  # the load t at which S is checked to be affine (no special value)
    "merge": 1e-13,  # breakpoints closer than this are one
    "window": 1e-11,  # relative half-width of the bracket that confirms a change at a candidate
}
#: |spectral abscissa| / sqrt(c) below which an undamped system counts as neutral.
NEUTRAL_ABSCISSA = 1e-9
#: (max |M0^-1 C|)^2 / max |M0^-1 S| (1, a squared damping ratio) beyond which a
#: damped point's eigenvalues come from QZ on the pencil ([[0, I], [-S, -C]],
#: blockdiag(I, M0)) instead of eig of the first-order matrix: under heavy damping
#: M0^-1 C (|A| ~ 7e4) leaves the slow eigenvalues (~ -1e-6) to the rounding of eig,
#: which then reports spurious instabilities (5-link chain, mu 1.2e4: 141 of 721 loads
#: with max Re s > 0 where mpmath gives -1e-6; QZ: none). QZ costs ~0.1 ms a point.
HEAVY_DAMPING = 1e4
#: |Im x| / |x| at or below which a squared frequency x (or an eigenvalue s) counts as
#: real. Rounding leaves ~1e-16; just past a Krein collision |Im x| grows like the
#: square root of the load step, so the load error this tolerance allows is ~ its square.
REAL_TOLERANCE = 1e-10
#: Kinds of loss of stability reported by ``critical_load`` ("none": no critical load).
KINDS: tuple[str, ...] = ("flutter", "divergence", "none", "unresolved")
#: Damping ratio (max |M0^-1 C| / (2 omega_s), omega_s^2 the size of M0^-1 S over the
#: loads) below which a damped point's stability cannot be decided in float64: the
#: damping's real parts (~ zeta omega_s) sink into the eigensolver's rounding
#: (~ 1e-16 omega_s; near a Hopf load they vanish linearly). Such points are
#: 'unresolved' (NaN loads), not the noise they gave (two-bar mu 1e-12: lam_cr 1.464333
#: for 1.4642857; mu 1e-20: 0.1072). The vanishing-damping load is
#: ``vanishing_damping_estimate`` (boundary --limit); undamped points are exact.
RESOLVED_DAMPING = 1e-10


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
    return _spectrum_of(mass, damping, stiffness)


def _spectrum_of(mass: np.ndarray, damping: np.ndarray, stiffness: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s (n, 2N) complex, undamped (n,) bool) of the matrices (n, N, N)."""
    undamped = ~np.any(damping != 0.0, axis=(1, 2))
    n, dof = mass.shape[0], mass.shape[1]
    s = np.empty((n, 2 * dof), dtype=np.complex128)
    damped = ~undamped
    if damped.any():
        a = first_order(mass[damped], damping[damped], stiffness[damped])
        s[damped] = np.linalg.eigvals(a)
        rate, stiff = _rate_sizes(a)
        heavy = np.flatnonzero(damped)[np.isfinite(rate) & (rate**2 > HEAVY_DAMPING * stiff)]
        if heavy.size:
            s[heavy] = _pencil_spectrum(mass[heavy], damping[heavy], stiffness[heavy])
    if undamped.any():
        root = np.sqrt(-_squared_frequencies(mass[undamped], stiffness[undamped]))
        s[undamped] = np.concatenate([root, -root], axis=1)
    return s, undamped


def _rate_sizes(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(max |M0^-1 C|, max |M0^-1 S|) per point (n,), read off the first-order matrices
    ``a`` (n, 2N, 2N) of ``first_order``, whose lower blocks are -M0^-1 S and -M0^-1 C:
    the damping rate (1/s) and the squared frequency scale (1/s^2) that HEAVY_DAMPING
    and RESOLVED_DAMPING compare."""
    dof = a.shape[-1] // 2
    with np.errstate(all="ignore"):
        return np.abs(a[:, dof:, dof:]).max(axis=(1, 2)), np.abs(a[:, dof:, :dof]).max(axis=(1, 2))


def _pencil_spectrum(mass: np.ndarray, damping: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
    """The 2N eigenvalues (n, 2N) of s^2 M0 + s C + S by QZ on ([[0, I], [-S, -C]],
    blockdiag(I, M0)), which never forms M0^-1 C (``HEAVY_DAMPING``)."""
    import scipy.linalg

    zero = np.zeros_like(mass)
    eye = np.broadcast_to(np.eye(mass.shape[1]), mass.shape)
    left = np.block([[zero, eye], [-stiffness, -damping]])
    right = np.block([[eye, zero], [zero, mass]])
    return np.asarray(scipy.linalg.eigvals(left, right), dtype=np.complex128).reshape(mass.shape[0], -1)


def eigenvalues(model: Model, params: Parameters) -> np.ndarray:
    """Eigenvalues s (n, 2N) of the linearisation at q = 0, complex, 1/s (at undamped
    points +-sqrt(-x) from the squared frequencies, see the module docstring)."""
    return _spectrum(model, params)[0]


def spectral_abscissa(model: Model, params: Parameters, s: np.ndarray | None = None) -> np.ndarray:
    """Largest real part of the eigenvalues (n,), 1/s: the linear growth rate.
    ``s``: the eigenvalues when the caller has them already."""
    return (eigenvalues(model, params) if s is None else s).real.max(axis=1)


def _kind_at(model: Model, params: Parameters) -> np.ndarray:
    """The kind of instability at each of ``params`` (unstable points): ``_kind_of``
    its eigenvalues, except where the spectrum resolves no instability but det S /
    det M0 <= 0 (an eigenvalue at or through 0 that the eigensolver rounds onto the
    imaginary axis, as at a divergence load narrowed to the last ulp): 'divergence'."""
    mass, damping, stiffness, _ = model.linear_matrices(params)
    s, undamped = _spectrum_of(mass, damping, stiffness)
    abscissa = s.real.max(axis=1)
    resolved = np.where(undamped, abscissa > 0.0, abscissa >= 0.0)
    static = np.linalg.slogdet(stiffness)[0] * np.linalg.slogdet(mass)[0] <= 0
    return np.where(static & ~resolved, "divergence", _kind_of(s))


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
    """(stable (n,) bool, s): the exact predicate of the load search.

    Besides the sign of the abscissa (module docstring) it requires det S / det M0 > 0
    (the product of the 2N eigenvalues, positive at every stable point: complex pairs
    give |s|^2, the real ones are negative and even in number). That necessary
    condition is exact where the abscissa is not: under heavy damping the eigenvalue
    that passes through 0 at det S = 0 is ~ det S / |C|, below the ~ eps |M0^-1 C| the
    2N x 2N eigensolver resolves (two-bar, mu = 1e6: +-1e-10 over loads 1e-4 wide)."""
    mass, damping, stiffness, _ = model.linear_matrices(params)
    s, undamped = _spectrum_of(mass, damping, stiffness)
    abscissa = s.real.max(axis=1)
    positive = np.linalg.slogdet(stiffness)[0] * np.linalg.slogdet(mass)[0] > 0
    return positive & np.where(undamped, abscissa <= 0.0, abscissa < 0.0), s


# ------------------------------------------------------------------ exact candidate loads


def bialternate_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The bialternate product A (.) B (..., K, K), K = m (m - 1) / 2, of (..., m, m)
    matrices: 1/2 (A x B + B x A) restricted to the exterior square (basis e_p ^ e_q,
    p > q, in ``np.tril_indices`` order; Govaerts, Numerical Methods for Bifurcations
    of Dynamical Equilibria, 2000, ch. 4):

        (A (.) B)_(p,q),(r,s) = 1/2 (a_pr b_qs - a_ps b_qr + b_pr a_qs - b_ps a_qr).

    A (.) A has the eigenvalues x_i x_j (i < j) of A's x; 2 A (.) I the sums x_i + x_j."""
    p, q = np.tril_indices(a.shape[-1], -1)
    rp, rq, cp, cq = p[:, None], q[:, None], p[None, :], q[None, :]
    return 0.5 * (
        a[..., rp, cp] * b[..., rq, cq] - a[..., rp, cq] * b[..., rq, cp]
        + b[..., rp, cp] * a[..., rq, cq] - b[..., rp, cq] * a[..., rq, cp]
    )  # fmt: skip


def bialternate_sum(a: np.ndarray) -> np.ndarray:
    """2 A (.) I (..., K, K): A x I + I x A on the exterior square, eigenvalues
    s_i + s_j (i < j); singular iff two eigenvalues of A sum to zero (a pair +-i omega:
    the Hopf test function of Guckenheimer, Myers and Sturmfels 1997)."""
    eye = np.broadcast_to(np.eye(a.shape[-1]), a.shape)
    return 2.0 * bialternate_product(a, eye)


def _pencil_roots(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The real roots t in (0, 1) of det(a - t b) = 0, per pencil (n, K, K) -> (n, K),
    NaN-padded: QZ (``scipy.linalg.eigvals``, homogeneous, so that the infinite
    eigenvalues of a singular b are no division); |Im t| <= CANDIDATES['imaginary'].
    A pencil QZ does not converge on gives no roots (the scan alone decides that
    point). A degenerate pencil (det(a - t b) == 0 for every t, e.g. 2 A (.) I of a
    partially damped system) gives whatever QZ makes of it: its roots are only
    breakpoints, each checked, so spurious ones cost time and nothing else (a test
    that discarded such pencils, by sigma_min / sigma_max at two probe loads, also
    discarded well-posed but ill-scaled ones: Hopf pencils at lam_max 1e5)."""
    n, size = a.shape[0], a.shape[-1]
    roots = np.full((n, size), np.nan)
    if n == 0 or size == 0:
        return roots
    import scipy.linalg

    with np.errstate(all="ignore"):
        failed = np.zeros(n, dtype=bool)
        try:
            alpha, beta = np.moveaxis(scipy.linalg.eigvals(a, b, homogeneous_eigvals=True), -2, 0)
        except (np.linalg.LinAlgError, ValueError):
            alpha, beta = np.full((n, size), np.nan + 0j), np.ones((n, size), dtype=np.complex128)
            for i in range(n):
                try:
                    alpha[i], beta[i] = scipy.linalg.eigvals(a[i], b[i], homogeneous_eigvals=True)
                except (np.linalg.LinAlgError, ValueError):
                    failed[i] = True
        t = np.where(beta != 0, alpha / np.where(beta != 0, beta, 1.0), np.inf)
        real = np.isfinite(t) & (np.abs(t.imag) <= CANDIDATES["imaginary"]) & (t.real > 0) & (t.real < 1)
    real &= ~failed[:, None]
    roots[real] = t.real[real]
    return roots


def _candidate_loads_of(
    mass: np.ndarray, damping: np.ndarray, s0: np.ndarray, s1: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(t (n, k), static (n, k) bool): every load t in (0, 1) at which an eigenvalue of
    M0 q'' + C q' + (s0 + t s1) q = 0 can reach the imaginary axis (NaN-padded, in no
    order), and whether it is a root of det S (an eigenvalue through s = 0). Matrices
    (n, N, N); M0 and C independent of t.

    1. s = 0: det(s0 + t s1) = 0, the N x N pencil (s0, -s1); any N.
    2. damped points (C != 0), s = +-i omega: two eigenvalues of the first-order
       matrix A(t) = A0 + t A1 sum to zero, det(2 A(t) (.) I) = 0; 2 A (.) I is linear
       in A, so a pencil of N (2N - 1) rows (Govaerts; only A's lower-left block
       -M0^-1 S depends on t).
    3. undamped points (C = 0): s = +-sqrt(-x), x the eigenvalues of W(t) = M0^-1 S(t),
       so (2) vanishes identically; stability changes where two x collide (Krein):
       P(t) = (2 W (.) I)^2 - 4 W (.) W has the eigenvalues (x_i - x_j)^2 (the two
       commute on the exterior square) and is quadratic in t, P0 + t P1 + t^2 P2, a
       quadratic eigenvalue problem of size N (N - 1) / 2, linearised as
       [[0, I], [-P0, -P1]] - t [[I, 0], [0, P2]].
    (2) and (3) only up to CANDIDATES['max_dof']; spurious roots (a real pair s, -s;
    a double x that does not split) cost only time, as every candidate is checked.
    Both are built in the time unit 1 / omega_s, omega_s^2 the size of W over the
    loads (W / omega_s^2 and M0^-1 C / omega_s: A's similar, scaled copy, whose pairs
    summing to zero are A's), so that their entries are of order one whatever the
    stiffness scale c or lam_max (unscaled, P ~ W^2 beside an identity lost its roots
    from c ~ 1e5 on)."""
    n, dof = mass.shape[0], mass.shape[1]
    parts = [_pencil_roots(s0, -s1)]
    static = [np.ones(parts[0].shape, dtype=bool)]
    if dof >= 2 and dof <= int(CANDIDATES["max_dof"]):
        undamped = ~np.any(damping != 0.0, axis=(1, 2))
        w0, w1 = np.linalg.solve(mass, s0), np.linalg.solve(mass, s1)
        scale = np.maximum(np.abs(w0).max(axis=(1, 2)), np.abs(w0 + w1).max(axis=(1, 2)))
        scale = np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)[:, None, None]  # omega_s^2
        w0, w1 = w0 / scale, w1 / scale
        damped = np.flatnonzero(~undamped)
        hopf = np.full((n, dof * (2 * dof - 1)), np.nan)
        if damped.size:
            eye = np.broadcast_to(np.eye(dof), (damped.size, dof, dof))
            rate = np.linalg.solve(mass[damped], damping[damped]) / np.sqrt(scale[damped])
            a0 = first_order(eye, rate, w0[damped])
            a1 = np.zeros_like(a0)
            a1[:, dof:, :dof] = -w1[damped]
            hopf[damped] = _pencil_roots(bialternate_sum(a0), -bialternate_sum(a1))
        still = np.flatnonzero(undamped)
        krein = np.full((n, dof * (dof - 1)), np.nan)
        if still.size:
            v0, v1 = w0[still], w1[still]
            b0, b1 = bialternate_sum(v0), bialternate_sum(v1)
            p0 = b0 @ b0 - 4.0 * bialternate_product(v0, v0)
            p1 = b0 @ b1 + b1 @ b0 - 8.0 * bialternate_product(v0, v1)
            p2 = b1 @ b1 - 4.0 * bialternate_product(v1, v1)
            k = p0.shape[-1]
            eye, zero = np.broadcast_to(np.eye(k), p0.shape), np.zeros_like(p0)
            left = np.block([[zero, eye], [-p0, -p1]])
            right = np.block([[eye, zero], [zero, p2]])
            krein[still] = _pencil_roots(left, right)
        parts += [hopf, krein]
        static += [np.zeros(hopf.shape, dtype=bool), np.zeros(krein.shape, dtype=bool)]
    return np.concatenate(parts, axis=1), np.concatenate(static, axis=1)


def _candidate_loads(model: Model, base: Parameters, lam_max: float) -> tuple[np.ndarray, np.ndarray]:
    """(lam (n, k), static (n, k) bool): ``_candidate_loads_of`` for the points of
    ``base`` on (0, lam_max), in units of lam. S(lam) = S(0) + (lam / lam_max) (S(lam_max)
    - S(0)) is checked at a third load (CANDIDATES['affine']; M0 and C must not
    change); a point where the model is not affine in lam gets no candidates."""
    n = len(base)
    probe = CANDIDATES["probe"]
    values = {k: np.tile(v, 3) for k, v in base.as_dict().items() if k != "lam"}
    loads = np.repeat(np.array([0.0, lam_max, probe * lam_max]), n)
    matrices = model.linear_matrices(model.batch(**values, lam=loads))
    mass, damping, stiffness, _ = (m.reshape(3, n, *m.shape[1:]) for m in matrices)
    s0, s1 = stiffness[0], stiffness[1] - stiffness[0]

    def size(m: np.ndarray) -> np.ndarray:
        return np.abs(m).max(axis=(-2, -1))

    tolerance = CANDIDATES["affine"]
    affine = size(stiffness[2] - s0 - probe * s1) <= tolerance * (size(s0) + size(s1))
    for m in (mass, damping):
        affine &= np.all(size(m[1:] - m[0]) <= tolerance * size(m[0]), axis=0)
    t, static = _candidate_loads_of(mass[0], damping[0], s0, s1)
    t[~affine] = np.nan
    return t * lam_max, static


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

    A damped point whose damping ratio is below RESOLVED_DAMPING is 'unresolved' in
    ``below`` and ``kind``, its loads NaN: float64 eigenvalues cannot decide it.
    """

    lam_stable: np.ndarray
    below: np.ndarray
    lam_cr: np.ndarray
    kind: np.ndarray


def _transitions(
    model: Model, base: Parameters, lam_max: float, keep: int | None = None
) -> tuple[np.ndarray, list[list[tuple]]]:
    """(stable at lam = 0 (n,) bool, per point the list of its changes of
    stability on [0, lam_max] in increasing lam: (lam, becomes_stable, kind of the
    unstable side); only the first ``keep`` of each point when given).

    The breakpoints of each point are the scan points and its exact candidate loads
    (``_candidate_loads``: every load where an eigenvalue can reach the imaginary axis,
    up to CANDIDATES['max_dof']); between two neighbouring ones stability cannot
    change, so the exact predicate at each sub-interval's midpoint decides it, and a
    change sits at the breakpoint between two sub-intervals that differ, however
    narrow they are. At a candidate b it is confirmed by the predicate at b -+ h (h =
    CANDIDATES['window'] |b|) and narrowed by bisection inside; where the predicate
    cannot resolve it there but det S changes sign across it (an eigenvalue through
    0, whose sign the eigensolver loses under heavy damping), it is b itself; where the
    predicate disagrees at b -+ h (a candidate off by more than h, or a change missed
    beside it), and at a scan point (a change no candidate predicted), it is bisected
    between the evaluation points that bracket it, as the plain scan did. Above
    CANDIDATES['max_dof'] only det S roots are candidates: there an interval narrower
    than the scan step lam_max / (scan_points - 1) can still be missed. The kind is
    read off the eigenvalues at the bracket's end on the unstable side."""
    n = len(base)
    scan = np.linspace(0.0, lam_max, int(SEARCH["scan_points"]))
    candidates, static = _candidate_loads(model, base, lam_max)
    merge = CANDIDATES["merge"] * lam_max
    points = np.sort(np.concatenate([np.broadcast_to(scan, (n, scan.size)), candidates], axis=1), axis=1)
    duplicate = np.zeros(points.shape, dtype=bool)
    duplicate[:, 1:] = points[:, 1:] - points[:, :-1] <= merge  # NaN (padding) compares False
    points = np.sort(np.where(duplicate, np.nan, points), axis=1)
    # Evaluated at lam = 0 itself and at every sub-interval's midpoint: a change between
    # evaluations c and c + 1 sits at breakpoint c (breakpoint 0 is lam = 0, where a
    # change missed by the breakpoints, above CANDIDATES['max_dof'], is still bisected).
    middle = np.concatenate([np.zeros((n, 1)), 0.5 * (points[:, :-1] + points[:, 1:])], axis=1)
    valid = ~np.isnan(middle)  # a prefix of each row
    at = np.nonzero(valid)
    stable = np.zeros(middle.shape, dtype=bool)
    stable[at] = _is_stable(model, base.take(at[0]).with_values(lam=middle[at]))[0]
    rows, cols = np.nonzero(valid[:, 1:] & (stable[:, 1:] != stable[:, :-1]))  # by point, then by lam
    if keep is not None and rows.size:
        rank = np.arange(rows.size) - np.searchsorted(rows, rows)  # position within its point
        rows, cols = rows[rank < keep], cols[rank < keep]
    changes: list[list[tuple]] = [[] for _ in range(n)]
    if not rows.size:
        return stable[:, 0], changes
    where, was_stable = points[rows, cols], stable[rows, cols]
    lower, upper = middle[rows, cols].copy(), middle[rows, cols + 1].copy()
    near = np.abs(candidates[rows] - where[:, None]) <= merge
    candidate, by_det = near.any(axis=1), (near & static[rows]).any(axis=1)
    half = CANDIDATES["window"] * np.maximum(np.abs(where), merge)
    h = np.minimum(half, 0.5 * np.minimum(where - lower, upper - where))  # inside both sub-intervals
    fixed = np.zeros(rows.size, dtype=bool)
    if candidate.any():
        c = np.flatnonzero(candidate)
        points_c = base.take(rows[c])
        ends = np.concatenate([where[c] - h[c], where[c] + h[c]])
        both = model.batch(**{k: np.tile(v, 2) for k, v in points_c.as_dict().items() if k != "lam"}, lam=ends)
        side = _is_stable(model, both)[0].reshape(2, c.size)
        det = np.linalg.slogdet(model.linear_matrices(both)[2])[0].reshape(2, c.size)
        left_ok, right_ok = side[0] == was_stable[c], side[1] != was_stable[c]
        fixed[c] = ~(left_ok & right_ok) & by_det[c] & (det[0] * det[1] < 0)
        inside = left_ok & right_ok | fixed[c]
        lower[c] = np.where(inside, ends[: c.size], np.where(left_ok, ends[c.size :], lower[c]))
        upper[c] = np.where(inside, ends[c.size :], np.where(left_ok, upper[c], ends[: c.size]))
    points = base.take(rows)
    for _ in range(int(SEARCH["bisections"])):
        halfway = 0.5 * (lower + upper)
        if np.all(fixed | (halfway <= lower) | (halfway >= upper)):
            break  # every bracket at float64 resolution: further halvings change nothing
        same = (_is_stable(model, points.with_values(lam=halfway))[0] == was_stable) | fixed
        lower = np.where(same & ~fixed, halfway, lower)
        upper = np.where(same, upper, halfway)
    kind = _kind_at(model, points.with_values(lam=np.where(was_stable, upper, lower)))
    lam = np.where(fixed, where, 0.5 * (lower + upper))
    for row, load, stable_below, how in zip(rows, lam, was_stable, kind, strict=True):
        changes[row].append((float(load), not bool(stable_below), str(how)))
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
    ``StabilityWindow``). Up to CANDIDATES['max_dof'] degrees of freedom every
    interval is found however narrow (exact candidate breakpoints, ``_transitions``);
    above it an interval (stable or unstable) narrower than the scan step
    lam_max / (scan_points - 1) can be missed unless it ends at a root of det S."""
    base = _base(model, fixed)
    lam_max = _checked_lam_max(model, lam_max)
    unresolved = _unresolved(model, base, lam_max)
    stable_at_0, changes = _transitions(model, base, lam_max, keep=2)  # the window's ends at most
    n = len(base)
    lam_stable = np.where(stable_at_0, 0.0, np.nan)
    lam_cr = np.full(n, np.nan)
    kind = np.full(n, "none", dtype="<U10")
    below = np.full(n, "none", dtype="<U10")
    unstable_at_0 = np.flatnonzero(~stable_at_0)
    if unstable_at_0.size:
        below[unstable_at_0] = _kind_at(model, base.take(unstable_at_0))
    for i, row in enumerate(changes):
        if not stable_at_0[i]:
            if not row:
                continue
            lam_stable[i], _, below[i] = row[0]
            row = row[1:]
        if row:
            lam_cr[i], _, kind[i] = row[0]
    lam_stable[unresolved] = lam_cr[unresolved] = np.nan
    below[unresolved] = kind[unresolved] = "unresolved"
    return StabilityWindow(lam_stable, below, lam_cr, kind)


def _unresolved(model: Model, base: Parameters, lam_max: float) -> np.ndarray:
    """(n,) bool: damped points whose damping ratio is below RESOLVED_DAMPING."""
    values = {k: np.tile(v, 2) for k, v in base.as_dict().items() if k != "lam"}
    loads = np.repeat(np.array([0.0, lam_max]), len(base))
    rate, stiff = _rate_sizes(first_order(*model.linear_matrices(model.batch(**values, lam=loads))[:3]))
    rate, stiff = rate.reshape(2, -1)[0], stiff.reshape(2, -1).max(axis=0)
    with np.errstate(all="ignore"):
        return (rate > 0) & (rate < 2 * RESOLVED_DAMPING * np.sqrt(stiff))


def stable_intervals(
    model: Model, lam_max: float | None = None, **fixed: float | np.ndarray
) -> list[list[tuple[float, float]]]:
    """Per point (broadcast over ``fixed``), every interval (start, end) of lam in
    [0, lam_max] on which q = 0 is stable, in increasing lam; end = NaN where it stays
    stable up to lam_max. Same breakpoints and bisection as ``stability_window``.
    ParameterError for a point whose damping is below RESOLVED_DAMPING (its
    intervals would be rounding noise)."""
    base = _base(model, fixed)
    lam_max = _checked_lam_max(model, lam_max)
    if _unresolved(model, base, lam_max).any():
        raise ParameterError(
            f"damping below what float64 eigenvalues resolve (a damping ratio under {RESOLVED_DAMPING:g}); allowed: "
            "no damping (exact) or a damping ratio of at least that (vanishing_damping_estimate: the limit)"
        )
    stable_at_0, changes = _transitions(model, base, lam_max)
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
    the follower force does no work). Above CANDIDATES['max_dof'] degrees of freedom
    an unstable window narrower than the scan step lam_max / (scan_points - 1) can be
    missed (``stability_window``).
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
