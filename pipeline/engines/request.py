"""What an engine is asked to measure while it integrates."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)  # eq=False: a field may be an array (no elementwise ==)
class ObservationRequest:
    """What to measure: envelope windows per run, the trailing fraction whose maxima
    are the amplitudes, the fraction of the run after which zero crossings count,
    and the escape radius (rad).

    Decay (off when ``decay_ratio`` is 0): a run whose last ``decay_windows`` (per
    run, or one count for all) complete envelope windows all stayed at or below
    decay_ratio x max_i |q_i(0)| is stopped there, as an escape is, and its
    ``decay_time`` (s) reported.
    """

    n_windows: int
    tail_fraction: float
    settle_fraction: float
    escape_radius: float
    decay_ratio: float = 0.0
    decay_windows: np.ndarray | int = 1
