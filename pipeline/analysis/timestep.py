"""Step sizes from the linear eigenvalues: ``dt: auto``.

RK4 applied to an oscillation with eigenvalue s makes a relative error of about
|s dt|^5 / 120 per step in the amplification factor, i.e. an error of
|s|^5 dt^4 / 120 (1/s) in the measured growth rate. ``auto_step`` takes the largest
dt that keeps that error a small share of the classifier's growth tolerance, and
never fewer than ``MIN_STEPS_PER_PERIOD`` steps per shortest period (the nonlinear
orbits oscillate faster than the linearisation at large amplitude).
"""

from __future__ import annotations

import numpy as np

from pipeline.analysis.linear import eigenvalues, rate_scale
from pipeline.models import Model, Parameters

#: Share of the growth tolerance that the integration error may use up.
ERROR_SHARE = 0.05
#: Fewest steps per period of the fastest oscillation.
MIN_STEPS_PER_PERIOD = 40.0
#: RK4's leading amplification-error coefficient, 1/5!.
RK4_ERROR_COEFFICIENT = 1.0 / 120.0
#: Largest |s dt| for any mode: half of RK4's stability limit on the real axis (2.785).
STABILITY_LIMIT = 0.5 * 2.785
#: Modes decaying faster than this (Re s / sqrt(c) below minus it) die out in the
#: transient and do not enter the measured growth rate, so only stability binds them.
FAST_DECAY = 0.5
#: Floor of the slowest rate in ``longest_period``, relative to sqrt(c) (two links).
SLOWEST_RATE = 1e-3


def auto_step(model: Model, params: Parameters, growth_tol: float, s: np.ndarray | None = None) -> np.ndarray:
    """The automatic time step per trajectory (n,), s.

    ``growth_tol`` is the classifier's dimensionless tolerance on growth rate /
    sqrt(c); the integration error may use ERROR_SHARE of it. ``s``: the linear
    eigenvalues (n, 2N) of ``model`` when the caller has them already.
    """
    s = eigenvalues(model, params) if s is None else s
    scale = rate_scale(model, params)
    lasting = s.real >= -FAST_DECAY * scale[:, None]
    slow = np.maximum(np.where(lasting, np.abs(s), 0.0).max(axis=1), scale)
    error_budget = ERROR_SHARE * growth_tol * scale
    accurate = (error_budget / (RK4_ERROR_COEFFICIENT * slow**5)) ** 0.25
    oscillation = np.maximum(np.abs(s.imag).max(axis=1), scale)
    resolved = 2.0 * np.pi / (MIN_STEPS_PER_PERIOD * oscillation)
    stable = STABILITY_LIMIT / np.maximum(np.abs(s).max(axis=1), scale)
    return np.minimum.reduce([accurate, resolved, stable])


#: An eigenvalue oscillates when |Im s| exceeds this fraction of |s| (LAPACK's
#: rounding leaves real eigenvalues with imaginary parts of order 1e-16 |s|).
OSCILLATING = 1e-9


def longest_swing(model: Model, params: Parameters, s: np.ndarray | None = None) -> np.ndarray:
    """2 pi / min max(|Im s|, |Re s|) over the oscillating linear eigenvalues (n,) s:
    the longest time scale of any oscillating mode, NaN where none oscillates. Unlike
    ``longest_period`` a slow real eigenvalue (next to a divergence boundary) does not
    enter: it swings nothing; nor does a pair damped nearly critically (|Im s| -> 0
    with |Re s| large: it dies within its swing, so its decay time is its time scale;
    -0.413 +- 0.017i at gamma 0.3, mu 2 gave a 365 s 'swing'). ``s`` as for ``auto_step``."""
    s = eigenvalues(model, params) if s is None else s
    omega = np.abs(s.imag)
    oscillating = omega > OSCILLATING * np.abs(s)
    slowest = np.where(oscillating, np.maximum(omega, np.abs(s.real)), np.inf).min(axis=1)
    with np.errstate(divide="ignore"):
        return np.where(np.isfinite(slowest), 2.0 * np.pi / slowest, np.nan)


def longest_period(model: Model, params: Parameters, s: np.ndarray | None = None) -> np.ndarray:
    """2 pi / min |s| over the linear eigenvalues (n,), s: the slowest time scale,
    used to size the envelope groups. ``s`` as for ``auto_step``.

    min |s| is floored at SLOWEST_RATE sqrt(c) (2 / N)^2 for N >= 2 links: the
    fundamental of a lumped column of N links is slower than its joint rate sqrt(c)
    by about N^2 (so the floor is that of the two-bar column, relative to its
    fundamental, for every N)."""
    slowest = np.abs(eigenvalues(model, params) if s is None else s).min(axis=1)
    floor = SLOWEST_RATE * rate_scale(model, params) * min(1.0, (2.0 / model.n_dof) ** 2)
    return 2.0 * np.pi / np.maximum(slowest, floor)
