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

from pipeline.analysis.linear import eigenvalues
from pipeline.models.legacy import Parameters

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


def auto_step(params: Parameters, growth_tol: float, s: np.ndarray | None = None) -> np.ndarray:
    """The automatic time step per trajectory (N,), s.

    ``growth_tol`` is the classifier's dimensionless tolerance on growth rate /
    sqrt(c); the integration error may use ERROR_SHARE of it. ``s``: the linear
    eigenvalues (N, 4) when the caller has them already.
    """
    s = eigenvalues(params) if s is None else s
    scale = np.sqrt(params.c)
    lasting = s.real >= -FAST_DECAY * scale[:, None]
    slow = np.maximum(np.where(lasting, np.abs(s), 0.0).max(axis=1), scale)
    error_budget = ERROR_SHARE * growth_tol * scale
    accurate = (error_budget / (RK4_ERROR_COEFFICIENT * slow**5)) ** 0.25
    oscillation = np.maximum(np.abs(s.imag).max(axis=1), scale)
    resolved = 2.0 * np.pi / (MIN_STEPS_PER_PERIOD * oscillation)
    stable = STABILITY_LIMIT / np.maximum(np.abs(s).max(axis=1), scale)
    return np.minimum.reduce([accurate, resolved, stable])


def longest_period(params: Parameters, s: np.ndarray | None = None) -> np.ndarray:
    """2 pi / min |s| over the linear eigenvalues (N,), s: the slowest time scale,
    used to size the envelope groups. ``s`` as for ``auto_step``."""
    slowest = np.abs(eigenvalues(params) if s is None else s).min(axis=1)
    return 2.0 * np.pi / np.maximum(slowest, 1e-3 * np.sqrt(params.c))
