"""Linear stability of the vertical position q = 0: Jacobian, eigenvalues, flutter load.

Linearised about q = 0 both models reduce to

    M0 q'' + mu D q' + S q = 0,   M0 = [[3, 1], [1, 1]],   S = c (K - lam B) - gamma G

with B = [[1, -1], [0, 0]] the (non-symmetric, circulatory) follower-force matrix.
The flutter load is found numerically for any (mu, c, kappa, beta, gamma): by
bracketing the first sign change of a stability margin on a scan in lam, then batched
bisection. With damping the margin is minus the spectral abscissa; without damping
the abscissa is exactly zero below the flutter load, so the margin is instead the
discriminant of the undamped eigenproblem (where two frequencies merge: the Krein
collision). The closed forms of model.md are tests of this, not the method.
"""

from __future__ import annotations

import numpy as np

from pipeline.models.legacy import Parameters

MASS_INVERSE = np.array([[1.0, -1.0], [-1.0, 3.0]]) / 2.0  # inverse of M0 = [[3, 1], [1, 1]]

#: Settings of the flutter-load search (data, not literals in the code).
SEARCH = {
    "lam_max": 60.0,  # largest load scanned for the first loss of stability
    "scan_points": 241,  # points of the bracketing scan on [0, lam_max]
    "bisections": 60,  # halvings of the bracket: far below float64 resolution
    "vanishing_mu": 1e-2,  # first mu / sqrt(c) of the vanishing-damping sequence
    "richardson_levels": 4,  # mu, mu/2, mu/4, ...; lam_cr is even in mu
}
#: |spectral abscissa| / sqrt(c) below which an undamped system counts as neutral.
NEUTRAL_ABSCISSA = 1e-9


def _matrices(params: Parameters) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness-plus-load S (N, 2, 2) and damping C = mu D (N, 2, 2), per m L^2."""
    lam, mu, c, kappa, beta, gamma = params.arrays()
    n = len(params)
    stiffness = np.empty((n, 2, 2))
    stiffness[:, 0, 0] = c * (1.0 + kappa - lam) - 3.0 * gamma
    stiffness[:, 0, 1] = c * (lam - kappa)
    stiffness[:, 1, 0] = -c * kappa
    stiffness[:, 1, 1] = c * kappa - gamma
    damping = np.empty((n, 2, 2))
    damping[:, 0, 0] = mu * (1.0 + beta)
    damping[:, 0, 1] = -mu * beta
    damping[:, 1, 0] = -mu * beta
    damping[:, 1, 1] = mu * beta
    return stiffness, damping


def jacobian(params: Parameters) -> np.ndarray:
    """The (N, 4, 4) Jacobian of y' = F(y) at y = 0 for y = [q1, q2, v1, v2] (1/s units)."""
    stiffness, damping = _matrices(params)
    n = len(params)
    jac = np.zeros((n, 4, 4))
    jac[:, 0, 2] = jac[:, 1, 3] = 1.0
    jac[:, 2:, :2] = -MASS_INVERSE @ stiffness
    jac[:, 2:, 2:] = -MASS_INVERSE @ damping
    return jac


def eigenvalues(params: Parameters) -> np.ndarray:
    """Eigenvalues (N, 4) of the linearisation, complex, 1/s."""
    return np.linalg.eigvals(jacobian(params))


def spectral_abscissa(params: Parameters, s: np.ndarray | None = None) -> np.ndarray:
    """Largest real part of the eigenvalues (N,), 1/s: the linear growth rate.
    ``s``: the eigenvalues when the caller has them already."""
    return (eigenvalues(params) if s is None else s).real.max(axis=1)


def linear_label(params: Parameters, abscissa: np.ndarray | None = None) -> np.ndarray:
    """'stable', 'flutter' or (undamped, all eigenvalues on the imaginary axis) 'neutral'.
    ``abscissa``: the spectral abscissa when the caller has it already."""
    abscissa = spectral_abscissa(params) if abscissa is None else abscissa
    neutral = (params.mu == 0) & (np.abs(abscissa) <= NEUTRAL_ABSCISSA * np.sqrt(params.c))
    return np.where(neutral, "neutral", np.where(abscissa < 0, "stable", "flutter"))


def stability_margin(params: Parameters) -> np.ndarray:
    """Positive where q = 0 is (at least marginally) stable, negative where it is not,
    continuous in lam so that its first zero is the critical load.

    Damped points: minus the spectral abscissa (1/s). Undamped points (mu = 0): the
    squared frequencies are the eigenvalues of A = M0^-1 S; they are real and
    positive (stable) iff tr A > 0, det A > 0 and tr^2 - 4 det >= 0, so the margin is
    the smallest of the three, made dimensionless with c.
    """
    margin = -spectral_abscissa(params) / np.sqrt(params.c)
    undamped = params.mu == 0
    if undamped.any():
        stiffness, _ = _matrices(params.take(undamped))
        a = MASS_INVERSE @ stiffness
        trace = np.trace(a, axis1=1, axis2=2)
        det = np.linalg.det(a)
        c = params.c[undamped]
        margin[undamped] = np.minimum.reduce([(trace * trace - 4.0 * det) / c**2, det / c**2, trace / c])
    return margin


def _batch_at(params: Parameters, lam: np.ndarray) -> Parameters:
    values = params.as_dict()
    values["lam"] = lam
    return Parameters.batch(**values)


def flutter_load(
    mu: float | np.ndarray,
    c: float | np.ndarray = 1.0,
    kappa: float | np.ndarray = 1.0,
    beta: float | np.ndarray = 1.0,
    gamma: float | np.ndarray = 0.0,
    lam_max: float = SEARCH["lam_max"],
) -> np.ndarray:
    """The critical follower load lam_cr: the smallest lam >= 0 at which q = 0 loses
    stability, per point (broadcast over the arguments).

    NaN where q = 0 is unstable already at lam = 0 (e.g. gravity beyond the
    springs) or stays stable up to ``lam_max``. An unstable window narrower than the
    scan step lam_max / (scan_points - 1) can be missed.
    """
    base = Parameters.batch(lam=0.0, mu=mu, c=c, kappa=kappa, beta=beta, gamma=gamma)
    n = len(base)
    scan = np.linspace(0.0, lam_max, int(SEARCH["scan_points"]))
    tiled = Parameters.batch(
        **{k: np.repeat(v, scan.size) for k, v in base.as_dict().items() if k != "lam"}, lam=np.tile(scan, n)
    )
    margins = stability_margin(tiled).reshape(n, scan.size)
    unstable = margins <= 0
    first = np.argmax(unstable, axis=1)
    found = unstable.any(axis=1) & (first > 0)
    lam_cr = np.full(n, np.nan)
    if not found.any():
        return lam_cr
    points = base.take(found)
    lower = scan[first[found] - 1].copy()
    upper = scan[first[found]].copy()
    for _ in range(int(SEARCH["bisections"])):
        middle = 0.5 * (lower + upper)
        stable = stability_margin(_batch_at(points, middle)) > 0
        lower = np.where(stable, middle, lower)
        upper = np.where(stable, upper, middle)
    lam_cr[found] = 0.5 * (lower + upper)
    return lam_cr


def vanishing_damping_load(
    c: float | np.ndarray = 1.0,
    kappa: float | np.ndarray = 1.0,
    beta: float | np.ndarray = 1.0,
    gamma: float | np.ndarray = 0.0,
) -> np.ndarray:
    """lam_0 = lim_{mu -> 0+} lam_cr(mu): the damped flutter load as damping vanishes.

    Computed as the limit of lam_cr along mu_k = mu_0 2^-k by Richardson
    extrapolation in mu^2 (lam_cr is even in mu: mu -> -mu, s -> -s leaves the
    characteristic polynomial unchanged). It differs from the undamped load
    (Ziegler's paradox) and depends on beta.
    """
    c_arr = np.asarray(c, dtype=np.float64)
    levels = int(SEARCH["richardson_levels"])
    mus = [SEARCH["vanishing_mu"] * np.sqrt(c_arr) * 0.5**k for k in range(levels)]
    table = [flutter_load(mu, c, kappa, beta, gamma) for mu in mus]
    for order in range(1, levels):
        factor = 4.0**order
        table = [(factor * fine - coarse) / (factor - 1.0) for coarse, fine in zip(table[:-1], table[1:], strict=True)]
    return table[0]


def natural_frequencies(params: Parameters) -> np.ndarray:
    """|s| of the linear eigenvalues (N, 4), rad/s: used to choose time steps."""
    return np.abs(eigenvalues(params))
