"""Labels from measured features: the features -> labels step.

The classifier keeps no state and never looks at the linear theory: a label follows
only from what the integrator measured (envelope growth rate fitted over the settled
part of the run, final amplitude, stationarity of the envelope, escape).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, fields

import numpy as np


class Label(enum.Enum):
    """Outcome of one run; ``str(label)`` is the stored value, ``.meaning`` the sentence."""

    STABLE = "stable"
    LIMIT_CYCLE = "limit_cycle"
    FLUTTER = "flutter"
    NEUTRAL = "neutral"
    UNDETERMINED = "undetermined"

    def __str__(self) -> str:
        return self.value

    @property
    def meaning(self) -> str:
        return LABEL_MEANINGS[self]


LABEL_MEANINGS: dict[Label, str] = {
    Label.STABLE: "The oscillation envelope decays: the vertical position is asymptotically stable.",
    Label.LIMIT_CYCLE: (
        "Damped motion settled on a bounded, stationary, non-decaying oscillation it was attracted to."
    ),
    Label.FLUTTER: "Divergent flutter: the motion left the escape radius or became non-finite.",
    Label.NEUTRAL: "Undamped bounded motion whose envelope neither decays nor grows.",
    Label.UNDETERMINED: (
        "Growth or decay too slow to tell by t_max; expected only next to a stability boundary "
        "(raise solver.t_max to decide it)."
    ),
}

#: Label order for tables and charts (also the categories of the stored column).
LABELS: tuple[str, ...] = tuple(label.value for label in Label)


@dataclass(frozen=True)
class Thresholds:
    """Classifier settings; every value is dimensionless so that labels respect the
    time-scale invariance tau = sqrt(c) t of the model.

    growth_tol         |envelope growth rate| / sqrt(c) at or below this is a flat envelope
    settle_fraction    trailing fraction of the run over which the envelope is fitted
    stationarity_tol   largest relative spread (max - min) / max of the settled
                       envelope for a limit cycle
    resolve_factor     a trend is resolved when the fitted envelope changes by this
                       factor over the settled part; a limit cycle must also have
                       moved the envelope by it from the initial amplitude (evidence
                       that it attracts), unless it holds still to cycle_drift
    cycle_drift        a damped run started near its cycle (so it moved little) is a
                       limit cycle when its fitted envelope changes by at most this
                       relative amount over the settled part: a decaying or growing
                       linear mode that flat lies within ~cycle_drift / settled time of
                       the boundary
    decay_ratio        an envelope below this fraction of the initial amplitude has
                       decayed: stable, whatever the fit says
    amplification_limit an undamped run whose envelope grew beyond this multiple of
                       its initial amplitude has fluttered, even if the geometry now
                       bounds it (neutral motion beats by far less, except right at
                       the undamped flutter load where the two modes merge)
    min_windows        fewest envelope windows (each at least two of the longest linear
                       periods) the fit needs; fewer and the run is extended
    """

    growth_tol: float = 1e-3
    settle_fraction: float = 0.5
    stationarity_tol: float = 0.05
    resolve_factor: float = 2.0
    cycle_drift: float = 0.01
    decay_ratio: float = 1e-6
    amplification_limit: float = 100.0
    min_windows: int = 4

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"classifier threshold {f.name} must be finite and positive, got {value!r}")
        if not 0 < self.settle_fraction < 1:
            raise ValueError(f"settle_fraction must lie in (0, 1), got {self.settle_fraction!r}")
        if self.amplification_limit <= 1:
            raise ValueError(f"amplification_limit must exceed 1, got {self.amplification_limit!r}")
        if self.resolve_factor <= 1:
            raise ValueError(f"resolve_factor must exceed 1, got {self.resolve_factor!r}")


def classify(features: dict[str, np.ndarray], damping: np.ndarray, c: np.ndarray, thresholds: Thresholds) -> np.ndarray:
    """One label per run (object array of ``Label`` values) from measured features,
    the run's damping (any non-negative measure of it, 0 exactly when undamped: the
    sum of the model's damping parameters) and its stiffness c (1/s^2, whose square
    root is the rate scale of the tolerances).

    A trend of the envelope is *resolved* when the fitted envelope changes by at
    least ``resolve_factor`` over the settled part (|growth_rate| x settled_duration
    >= ln resolve_factor): longer runs resolve slower trends, which is why the
    caller extends undetermined runs up to t_max. Rules, first match wins:

    1. escaped (left the escape radius or non-finite)                  -> flutter
    2. undamped (damping = 0) with resolved growth, or an envelope beyond
       amplification_limit x its initial amplitude                     -> flutter
       (nothing can make an orbit attract without damping: the equilibrium
       fluttered and only the geometry bounds the motion)
    3. settled envelope below decay_ratio x initial amplitude          -> stable
    4. resolved decay                                                  -> stable
    5. undamped, flat (|growth_rate| / sqrt(c) <= growth_tol)          -> neutral
    6. damped, flat, stationary (spread <= stationarity_tol), and moved from its
       initial amplitude by resolve_factor or more (it was attracted) or
       holding its envelope to cycle_drift over the settled part       -> limit_cycle
    7. anything else (still growing, or flat but not shown to attract) -> undetermined
    """
    n = damping.shape[0]
    labels = np.full(n, Label.UNDETERMINED, dtype=object)
    escaped = np.isfinite(features["escape_time"])
    growth = features["growth_rate"]
    initial = features["initial_amplitude"]
    settled = features["settled_amplitude"]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(initial > 0, settled / initial, np.where(settled > 0, np.inf, 1.0))
        trend = growth * features["settled_duration"]
    fitted = np.isfinite(growth)
    resolved = np.log(thresholds.resolve_factor)
    flat = fitted & (np.abs(growth) / np.sqrt(c) <= thresholds.growth_tol)
    moved = (ratio >= thresholds.resolve_factor) | (ratio <= 1.0 / thresholds.resolve_factor)
    stationary = features["envelope_spread"] <= thresholds.stationarity_tol
    damped = damping > 0

    rules = [
        (escaped, Label.FLUTTER),
        (~damped & fitted & (trend >= resolved), Label.FLUTTER),
        (~damped & (ratio >= thresholds.amplification_limit), Label.FLUTTER),
        (settled <= thresholds.decay_ratio * initial, Label.STABLE),
        (fitted & (trend <= -resolved), Label.STABLE),
        (~damped & flat, Label.NEUTRAL),
        (damped & flat & stationary & (moved | (np.abs(trend) <= thresholds.cycle_drift)), Label.LIMIT_CYCLE),
    ]
    undecided = np.ones(n, dtype=bool)
    for condition, label in rules:
        chosen = undecided & condition
        labels[chosen] = label
        undecided &= ~condition
    return labels
