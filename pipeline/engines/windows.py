"""The envelope-window arithmetic that both engines share, written once.

A run of n_steps steps is cut into W equal windows; the state after step k
(1-based, time k dt) belongs to window floor((k W - 1) / n_steps), at most W - 1:
window w holds the times in (w T/W, (w + 1) T/W]. These functions take scalars or
numpy arrays, and the numba engine compiles the very same functions (``numba.njit``
of them), so the two engines cannot drift apart. They are written with ufuncs and
arithmetic only (no ``np.where``, which numba evaluates to a 0-d array, an
allocation in its step loop), so that compiled they stay scalar code.
"""

from __future__ import annotations

import numpy as np

#: "Never" for integer step counters (a step number no run reaches).
NEVER = np.iinfo(np.int64).max


def window_of(step, n_steps, n_windows):
    """The envelope window of the state after step ``step`` of an ``n_steps``-step run."""
    return np.minimum((step * n_windows - 1) // n_steps, n_windows - 1)


def next_boundary(window, n_steps, n_windows):
    """The first step whose window follows ``window`` (the smallest step with
    step W - 1 >= (window + 1) n_steps); NEVER from the last window (windows are >= 0,
    so the boundary is positive and the maximum with 0 or NEVER selects it or NEVER)."""
    boundary = ((window + 1) * n_steps + n_windows) // n_windows
    return np.maximum(boundary, (window >= n_windows - 1) * NEVER)


def first_step_at(n_steps, fraction: float):
    """The first step (1-based) at or after ``fraction`` of an ``n_steps``-step run."""
    return np.maximum(np.ceil(fraction * n_steps).astype(np.int64), 1)
