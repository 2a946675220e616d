"""Labels from measured features: the features -> labels step.

The classifier keeps no state and never looks at the linear theory's verdict: a label
follows only from what the integrator measured (time scales aside: the envelope
windows and the rest rule's least duration are sized from the linear periods) (envelope growth rates fitted over the
settled part of the run with their standard errors, amplitudes, stationarity of the
envelope, zero crossings, the final speed, escape) and, for cycles, from the
periodic orbit that ``pipeline.analysis.periodic`` found (``certify``).

Two physical facts shape the rules:
- Without damping the follower system is time-reversible (t -> -t, v -> -v maps
  solutions to solutions), so it has no attractors: an undamped run can neither
  decay (it is never ``stable``) nor be attracted to a cycle. An undamped run that
  grew from its start, even into bounded, strongly modulated motion, shows that the
  equilibrium fluttered; only the geometry bounds it: ``flutter``.
- A fitted trend counts only when it is significant: larger than ``significance``
  standard errors of the fit. A beating envelope scatters about its fit and gives no
  significant trend however large its slope; an exponential one does at once.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, fields

import numpy as np

from pipeline.classification.features import GROUP_PERIODS


class Label(enum.Enum):
    """Outcome of one run; ``str(label)`` is the stored value, ``.meaning`` the sentence."""

    STABLE = "stable"
    LIMIT_CYCLE = "limit_cycle"
    FLUTTER = "flutter"
    DIVERGENCE = "divergence"
    NEUTRAL = "neutral"
    UNDETERMINED = "undetermined"

    def __str__(self) -> str:
        return self.value

    @property
    def meaning(self) -> str:
        return LABEL_MEANINGS[self]


LABEL_MEANINGS: dict[Label, str] = {
    Label.STABLE: (
        "Damped motion whose envelope decays significantly to the end, well below its start: asymptotically stable."
    ),
    Label.LIMIT_CYCLE: (
        "Damped motion settled on a bounded, stationary, non-decaying oscillation it was attracted to "
        "(certified when a stable periodic orbit was found by shooting)."
    ),
    Label.FLUTTER: (
        "The equilibrium fluttered: the motion diverged (left the divergence radius, went non-finite or "
        "reached a singular mass matrix), or, undamped, grew from its start."
    ),
    Label.DIVERGENCE: (
        "Static divergence: the motion left the equilibrium without oscillating, and ran away or "
        "(damped) came to rest displaced."
    ),
    Label.NEUTRAL: "Undamped bounded motion that did not grow from its start.",
    Label.UNDETERMINED: (
        "No significant trend and no cycle found by t_max; expected only next to a stability boundary "
        "(raise solver.t_max to decide it)."
    ),
}

#: Label order for tables and charts (also the categories of the stored column).
LABELS: tuple[str, ...] = tuple(label.value for label in Label)


@dataclass(frozen=True)
class Thresholds:
    """Classifier settings; every value is dimensionless so that labels respect the
    time-scale invariance tau = sqrt(c) t of the model.

    growth_tol          |envelope growth rate| / sqrt(c) at or below this is a flat envelope
    significance        a fitted growth rate counts as a trend only when it exceeds this
                        many of its standard errors (3: a 0.3 % chance for Gaussian scatter)
    settle_fraction     trailing fraction of the run over which the envelope is fitted
    stationarity_tol    largest relative spread (max - min) / max of the settled
                        envelope for a limit cycle
    resolve_factor      a growth is resolved when the fitted envelope grows by this
                        factor over the settled part; an uncertified limit cycle must
                        also have moved the envelope by it from the initial amplitude
                        (evidence that it attracts), and a decaying run must end this
                        factor below its start to be stable (a run that swung up and
                        decays slowly back near its start amplitude may be settling on
                        a cycle there, or coasting along a slow transient: not yet
                        evidence that q = 0 attracts)
    decay_ratio         an envelope below this fraction of the initial amplitude has
                        decayed: stable, whatever the fit says
    amplification_limit an undamped run whose envelope peaked beyond this multiple of
                        its initial amplitude grew from its start: flutter (neutral
                        motion beats by far less, except right at the undamped flutter
                        load where the two modes merge)
    rest_tol            a run has come to rest when its final speed max_i |v_i| is below
                        this fraction of sqrt(c) x its settled amplitude
    floquet_margin      a periodic orbit is a stable cycle when its largest nontrivial
                        Floquet multiplier has modulus below 1 - floquet_margin
    min_windows         fewest envelope windows (each at least two of the longest linear
                        periods) the fit needs; fewer and the run is extended
    """

    growth_tol: float = 1e-3
    significance: float = 3.0
    settle_fraction: float = 0.5
    stationarity_tol: float = 0.05
    resolve_factor: float = 2.0
    decay_ratio: float = 1e-6
    amplification_limit: float = 10.0
    rest_tol: float = 1e-3
    floquet_margin: float = 1e-6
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
        if self.floquet_margin >= 1:
            raise ValueError(f"floquet_margin must lie in (0, 1), got {self.floquet_margin!r}")


def significant(rate: np.ndarray, stderr: np.ndarray, significance: float) -> np.ndarray:
    """Whether each fitted rate exceeds ``significance`` standard errors (False where
    either is NaN: too few groups to tell)."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(rate) & np.isfinite(stderr) & (np.abs(rate) > significance * stderr)


def _saw_its_swing(features: dict[str, np.ndarray], thresholds: Thresholds) -> np.ndarray | bool:
    """Whether each run lasted min_windows x GROUP_PERIODS of its longest swing (rule 6;
    True where ``run_length`` or ``swing_period`` is not given, or no mode swings)."""
    if "run_length" not in features or "swing_period" not in features:
        return True
    with np.errstate(invalid="ignore"):
        short = features["run_length"] < thresholds.min_windows * GROUP_PERIODS * features["swing_period"]
    return ~short


def classify(features: dict[str, np.ndarray], damping: np.ndarray, c: np.ndarray, thresholds: Thresholds) -> np.ndarray:
    """One label per run (object array of ``Label`` values) from measured features,
    the run's damping (any non-negative measure of it, 0 exactly when undamped: the
    sum of the model's damping parameters) and its stiffness c (1/s^2, whose square
    root is the rate scale of the tolerances).

    ``start_amplitude`` is max_i |q_i(0)| (or the first window's envelope when the run
    starts at q = 0 with a velocity); ``peak_amplitude`` the largest envelope value.
    A trend is *significant* when the fitted rate exceeds ``significance`` standard
    errors, *resolved* when the envelope changes by ``resolve_factor`` over the
    settled part. Rules, first match wins:

    0. escaped without a velocity ever reversing (a monotone runaway)   -> divergence
    1. escaped otherwise (past the radius, non-finite, singular mass)  -> flutter
    undamped (damping = 0):
    2. peak beyond amplification_limit x start, or significant resolved growth
                                                                        -> flutter
    3. an envelope was fitted (bounded, no growth from the start)       -> neutral
    damped:
    4. settled envelope below decay_ratio x initial amplitude           -> stable
    5. significant decay over the settled part that still goes on in its last half
       (the late fit is significant and negative, or too short to tell), ending
       clearly below the start: settled envelope at most start / resolve_factor
                                                                        -> stable
    6. at rest (final speed below rest_tol x sqrt(c) x settled amplitude, no zero
       crossing in the settled part), grown past resolve_factor x the start, in a
       run that lasted min_windows x GROUP_PERIODS of its longest swing (features
       ``run_length``, s, and ``swing_period``, s: ``timestep.longest_swing``,
       the longest time scale of an oscillating linear mode, NaN where none
       oscillates; either missing: no bound). A shorter run cannot tell rest from
       the slow swing of a mode far slower than sqrt(c): the 3-link chain's
       40,000 s swing under a tip mass of 1e6 read divergence after 4000 s. A slow
       real eigenvalue (next to a divergence boundary) swings nothing and sets no
       bound.                                                   -> divergence
    7. flat (|late rate| / sqrt(c) <= growth_tol, or no significant late trend),
       stationary (spread <= stationarity_tol), and moved from its initial
       amplitude by resolve_factor or more (it was attracted)           -> limit_cycle
    8. anything else (still growing, or not shown to attract)           -> undetermined

    A stable periodic orbit found by shooting overrides rules 5-8 (``certify``); where
    runs are certified, an uncertified limit cycle whose envelope still grows
    significantly in its last half is undetermined (``unsettled_cycles``). A run
    that started near its cycle and held its envelope (no evidence that the cycle
    attracts) is a limit cycle only that way: on the boundary itself the equilibrium
    decays too slowly to tell from a cycle, and only the orbit (or its absence) can.
    """
    n = damping.shape[0]
    labels = np.full(n, Label.UNDETERMINED, dtype=object)
    escaped = np.isfinite(features["escape_time"])
    growth = features["growth_rate"]
    late = features["late_growth_rate"]
    initial = features["initial_amplitude"]
    start = features["start_amplitude"]
    settled = features["settled_amplitude"]
    sig = thresholds.significance
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(initial > 0, settled / initial, np.where(settled > 0, np.inf, 1.0))
        amplification = np.where(start > 0, features["peak_amplitude"] / start, 1.0)
        trend = growth * features["settled_duration"]
        at_rest = features["final_speed"] <= thresholds.rest_tol * np.sqrt(c) * settled
    fitted = np.isfinite(growth)
    resolved = np.log(thresholds.resolve_factor)
    growth_significant = significant(growth, features["growth_rate_stderr"], sig)
    late_significant = significant(late, features["late_growth_rate_stderr"], sig)
    late_fitted = np.isfinite(features["late_growth_rate_stderr"])
    with np.errstate(invalid="ignore"):
        growing = growth_significant & (growth > 0) & (trend >= resolved)
        decaying = growth_significant & (growth < 0) & ((late_significant & (late < 0)) | ~late_fitted)
        flat = fitted & (
            (np.abs(np.where(late_fitted, late, growth)) / np.sqrt(c) <= thresholds.growth_tol)
            | (late_fitted & ~late_significant)
        )
    moved = (ratio >= thresholds.resolve_factor) | (ratio <= 1.0 / thresholds.resolve_factor)
    # The run left its start: its envelope grew past resolve_factor x the start amplitude
    # (a slow decay from there is an approach to a cycle or a buckled state, not stability).
    # A decay is evidence of stability only once the envelope ended resolve_factor below
    # the start (fallen): four cells of lambda_q0_subcritical swung up to 2.2-2.6 rad and
    # decayed slowly back to 0.8-1.3 x their start (at the auto step; DOP853 escapes).
    with np.errstate(invalid="ignore", divide="ignore"):
        grown = settled >= thresholds.resolve_factor * start
        fallen = settled * thresholds.resolve_factor <= start
    stationary = features["envelope_spread"] <= thresholds.stationarity_tol
    oscillating = features["crossings"] > 0
    damped = damping > 0
    undamped = ~damped

    rules = [
        (escaped & (features["turns"] == 0), Label.DIVERGENCE),
        (escaped, Label.FLUTTER),
        (undamped & ((amplification >= thresholds.amplification_limit) | growing), Label.FLUTTER),
        (undamped & fitted, Label.NEUTRAL),
        (undamped, Label.UNDETERMINED),
        (settled <= thresholds.decay_ratio * initial, Label.STABLE),
        (decaying & fallen, Label.STABLE),
        (~oscillating & at_rest & grown & _saw_its_swing(features, thresholds), Label.DIVERGENCE),
        (flat & stationary & oscillating & moved, Label.LIMIT_CYCLE),
    ]
    undecided = np.ones(n, dtype=bool)
    for condition, label in rules:
        chosen = undecided & condition
        labels[chosen] = label
        undecided &= ~condition
    return labels


def certification_candidates(labels: np.ndarray, damping: np.ndarray, features: dict[str, np.ndarray]) -> np.ndarray:
    """The damped runs whose label a periodic orbit can confirm or change: every
    limit cycle and undetermined run, and the stable runs that were not stopped as
    decayed (an approach to a cycle from above also decays significantly: from a
    start at 1 rad onto a 0.25 rad cycle just above the boundary it did)."""
    slow_stable = (labels == Label.STABLE) & ~np.isfinite(features["decay_time"])
    not_escaped = ~np.isfinite(features["escape_time"])
    wanted = (labels == Label.LIMIT_CYCLE) | (labels == Label.UNDETERMINED) | slow_stable
    return wanted & (damping > 0) & not_escaped


def certify(
    labels: np.ndarray, cycles: dict[str, np.ndarray], candidates: np.ndarray, thresholds: Thresholds
) -> tuple[np.ndarray, np.ndarray]:
    """Labels after the periodic orbits found from the ``candidates`` (bool mask;
    ``cycles``: the arrays of ``pipeline.analysis.periodic.find_cycles`` for them, in
    mask order) and the ``certified`` flag: a converged orbit whose largest nontrivial
    Floquet multiplier (plus ``floquet_trivial_error``, the multipliers' error, where
    ``cycles`` has it) is below 1 - floquet_margin is a stable cycle, and the run that
    found it is a certified limit cycle (an undetermined or slowly decaying run
    included). A run labelled limit_cycle whose orbit is unstable, or that found none,
    keeps its label uncertified."""
    labels = labels.copy()
    certified = np.zeros(labels.shape[0], dtype=bool)
    index = np.flatnonzero(candidates)
    # The multipliers' error (|trivial multiplier - 1|, where given) counts against stability.
    error = cycles.get("floquet_trivial_error", 0.0)
    with np.errstate(invalid="ignore"):
        stable = cycles["cycle_converged"] & (cycles["floquet_max"] + error < 1.0 - thresholds.floquet_margin)
    labels[index[stable]] = Label.LIMIT_CYCLE
    certified[index[stable]] = True
    return labels, certified


def unsettled_cycles(
    labels: np.ndarray, certified: np.ndarray, features: dict[str, np.ndarray], thresholds: Thresholds
) -> np.ndarray:
    """Labels with the uncertified limit cycles whose envelope still grows significantly
    in its last half (late_growth_rate > 0 beyond ``significance`` standard errors)
    made undetermined; for studies that certify. Rule 7 calls a growth below growth_tol
    flat, and a run approaching a stable cycle from below is one; but such a cycle
    certifies (shooting finds it), and one that does not may be no cycle at all: on the
    subcritical two-link chain at lam 2.22 runs held 1.17-1.34 rad with late growth
    1e-5-1e-4 1/s (flat by growth_tol) and DOP853 shows the drift going on to an
    escape at t = 2116 s (the large cycle has vanished there: a slow passage)."""
    labels = labels.copy()
    with np.errstate(invalid="ignore"):
        growing = significant(
            features["late_growth_rate"], features["late_growth_rate_stderr"], thresholds.significance
        ) & (features["late_growth_rate"] > 0)
    labels[(labels == Label.LIMIT_CYCLE) & ~certified & growing] = Label.UNDETERMINED
    return labels
