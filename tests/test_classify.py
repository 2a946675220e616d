"""Labels from measured features, checked against scipy DOP853 reference runs.

The reference trajectory (DOP853 at rtol 1e-11) is sampled on the RK4 time grid and
fed through the same observers; its features and label must match the RK4 pipeline's.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.analysis.timestep import longest_period
from pipeline.classification.classify import (
    LABEL_MEANINGS,
    LABELS,
    Label,
    Thresholds,
    certification_candidates,
    certify,
    classify,
    unsettled_cycles,
)
from pipeline.classification.features import fit_envelope
from pipeline.engines.dense import hermite_peak
from pipeline.engines.observers import Envelope, TailMaximum, Turns, ZeroCrossings
from pipeline.engines.schedule import Schedule
from pipeline.models import get_model
from pipeline.study.config import SolverConfig
from pipeline.study.simulate import AMPLITUDE_TAIL, DECAY_HOLD_PERIODS, ENVELOPE_WINDOWS, run_batch

SOLVER = SolverConfig(t_end=400.0, t_max=1600.0, dt=None, engine="numpy")


DEFAULT_THRESHOLDS = Thresholds()


def reference_label(model, lam, mu, t_end, dt, thresholds=DEFAULT_THRESHOLDS, radius=SOLVER.escape_radius):
    """Features and label of a DOP853 run sampled every dt up to t_end."""
    model = get_model("ziegler", model)
    params = model.batch(lam=lam, mu=mu)
    schedule = Schedule.from_step(t_end, dt).for_batch(1)
    n = int(schedule.n_steps[0])
    times = schedule.dt[0] * np.arange(1, n + 1)

    def leaves(_t, y):
        return radius - max(abs(y[0]), abs(y[1]))

    leaves.terminal = True

    def singular(_t, y):
        """model.md: det M = 3 - m12^2 with m12 = 1 - d^2/2 in the cubic model; the
        engines call the state invalid once det M / (m11 m22) = det M / 3 <= 1e-6."""
        m12 = 1 - (y[0] - y[1]) ** 2 / 2
        return (3 - m12**2) / 3 - 1e-6 if model.variant == "cubic" else 1.0

    singular.terminal = True
    from scipy.integrate import solve_ivp

    sol = solve_ivp(
        lambda _t, y: model.derivative(params, y.reshape(4, 1)).ravel(),
        (0, t_end),
        [0.01, 0.01, 0, 0],
        method="DOP853",
        rtol=1e-11,
        atol=1e-30,
        events=[leaves, singular],
        dense_output=True,
    )
    ends = [events[0] for events in sol.t_events if events.size]
    if sol.status == -1:  # the step collapsed: the state blew up (a singular mass matrix ahead)
        ends.append(sol.t[-1])
    escape = min(ends) if ends else np.nan
    n_windows = min(ENVELOPE_WINDOWS, n)
    window = schedule.t_end / n_windows
    # The decay rule of run_batch: stop once the envelope stayed below decay_ratio x
    # the start for DECAY_HOLD_PERIODS of the longest linear period.
    hold = int(np.ceil(DECAY_HOLD_PERIODS * longest_period(model, params)[0] / window[0]))
    observers = [
        Envelope(n_windows, thresholds.decay_ratio, hold),
        TailMaximum(AMPLITUDE_TAIL),
        ZeroCrossings(thresholds.settle_fraction),
        Turns(),
    ]
    y0 = model.initial_state(1, q1_0=0.01, q2_0=0.01)
    for observer in observers:
        observer.start(y0, schedule)
    frozen = y0[:, 0]
    decay, decay_step = np.nan, None
    for step, t in enumerate(times, start=1):
        before = frozen
        if (not np.isfinite(escape) or t < escape) and decay_step is None:
            frozen = sol.sol(t)
            # the maxima within the step, from the same dense output the engines use
            peaks = hermite_peak(before[:2], frozen[:2], before[2:], frozen[2:], schedule.dt[0]).reshape(2, 1)
        else:
            peaks = np.abs(frozen[:2]).reshape(2, 1)
        for observer in observers:
            decided = observer.update(step, np.array([t]), frozen.reshape(4, 1), peaks.max(axis=0), peaks)
            if decided is not None and decay_step is None:
                decay, decay_step = t, step
    features = {
        **observers[1].result(),
        **observers[2].result(),
        **observers[3].result(),
        "escape_time": np.array([escape]),
        "decay_time": np.array([decay]),
    }
    filled = np.array([n_windows if np.isnan(escape) else int(np.ceil(escape / window[0]))])
    if decay_step is not None:
        filled[0] = (decay_step * n_windows - 1) // n  # the complete windows before it
    period = np.maximum(longest_period(model, params), np.nan_to_num(features["period"]))
    if decay_step is not None:
        period = longest_period(model, params)
    features.update(
        fit_envelope(
            observers[0].result()["envelope"],
            window,
            period,
            thresholds.settle_fraction if decay_step is None else 1.0,  # a decayed run: all of it
            np.clip(filled, 1, None),
        )
    )
    features["start_amplitude"] = np.array([0.01])
    features["final_speed"] = np.array([max(abs(frozen[2]), abs(frozen[3]))])
    return features, classify(features, params.mu, params.c, thresholds)[0]


CASES = [
    # model, lam, mu, expected label: well inside each region
    ("cubic", 1.0, 0.1, Label.STABLE),  # the paper's stable case
    ("cubic", 4.0, 2.0, Label.LIMIT_CYCLE),  # the paper's limit cycle
    pytest.param("cubic", 15.0, 0.1, Label.FLUTTER, marks=pytest.mark.slow),  # far beyond the boundary: escapes
    # undamped above 7/2 - sqrt 2: grew into bounded motion (issue 13)
    pytest.param("cubic", 2.15, 0.0, Label.FLUTTER, marks=pytest.mark.slow),
    pytest.param("exact", 4.0, 0.0, Label.FLUTTER, marks=pytest.mark.slow),
    ("cubic", 1.0, 0.0, Label.NEUTRAL),  # undamped, below 7/2 - sqrt 2
    pytest.param("exact", 0.5, 0.0, Label.NEUTRAL, marks=pytest.mark.slow),
    pytest.param("exact", 3.0, 0.5, Label.LIMIT_CYCLE, marks=pytest.mark.slow),
    pytest.param("cubic", 1.0, 2.0, Label.STABLE, marks=pytest.mark.slow),
]


@pytest.mark.slow  # > 1.5 s: the default run stays under 2 min on the 2-core machine
@pytest.mark.parametrize(("model", "lam", "mu", "expected"), CASES)
def test_label_matches_dop853_reference(model, lam, mu, expected):
    variant = get_model("ziegler", model)
    ours = run_batch(variant, variant.batch(lam=lam, mu=mu), variant.initial_state(1), SOLVER, Thresholds())
    reference, label = reference_label(model, lam, mu, ours["t_end_used"][0], ours["dt"][0])
    assert label == expected
    assert ours["label"][0] == str(expected)
    if np.isfinite(reference["decay_time"][0]):
        # stopped as decayed at the same step, with the same stable label
        assert ours["decay_time"][0] == pytest.approx(reference["decay_time"][0], rel=1e-12)
    if expected is Label.FLUTTER:
        # both diverged, or both stayed bounded (undamped motion grown from its start);
        # the moment of divergence through the singular mass matrix is chaotic-sensitive
        assert np.isfinite(ours["escape_time"][0]) == np.isfinite(reference["escape_time"][0])
    else:
        for name in ("amplitude_q1", "amplitude_q2", "settled_amplitude"):
            # equal up to RK4's truncation error at the automatic step (its order is
            # checked in test_integrate)
            assert ours[name][0] == pytest.approx(reference[name][0], rel=1e-3), name
        assert ours["growth_rate"][0] == pytest.approx(reference["growth_rate"][0], rel=1e-3, abs=1e-6)
        assert ours["period"][0] == pytest.approx(reference["period"][0], rel=1e-5, nan_ok=True)


def _features(**overrides):
    """A damped run settled on a clean cycle: flat, stationary, grown 100x from its start."""
    base = {
        "escape_time": np.array([np.nan]),
        "growth_rate": np.array([0.0]),
        "growth_rate_stderr": np.array([1e-6]),
        "late_growth_rate": np.array([0.0]),
        "late_growth_rate_stderr": np.array([1e-6]),
        "settled_duration": np.array([200.0]),
        "start_amplitude": np.array([0.01]),
        "initial_amplitude": np.array([0.01]),
        "settled_amplitude": np.array([1.0]),
        "peak_amplitude": np.array([1.0]),
        "envelope_spread": np.array([0.001]),
        "crossings": np.array([30]),
        "turns": np.array([120]),
        "final_speed": np.array([0.5]),
    }
    return base | {k: np.array([v]) for k, v in overrides.items()}


@pytest.mark.parametrize(
    ("overrides", "mu", "expected"),
    [
        ({"escape_time": 12.0}, 0.1, Label.FLUTTER),
        ({"escape_time": 12.0}, 0.0, Label.FLUTTER),
        # ran away without a velocity ever reversing: static divergence
        ({"escape_time": 12.0, "turns": 0}, 0.1, Label.DIVERGENCE),
        ({"escape_time": 12.0, "turns": 0}, 0.0, Label.DIVERGENCE),
        ({"settled_amplitude": 1e-12, "peak_amplitude": 0.01}, 0.1, Label.STABLE),
        # a clean exponential decay: significant though far from resolved (issue 13, 4.),
        # ended resolve_factor (2) below its start
        ({"growth_rate": -3e-4, "late_growth_rate": -3e-4, "settled_amplitude": 0.0049, "peak_amplitude": 0.01},
         0.01, Label.STABLE),
        # ... not yet below start / resolve_factor: the run is extended, not labelled
        ({"growth_rate": -3e-4, "late_growth_rate": -3e-4, "settled_amplitude": 0.009, "peak_amplitude": 0.01},
         0.01, Label.UNDETERMINED),
        # swung up to 2.36 rad and decayed significantly back to 0.78 x its 1.5 rad start
        # (lambda_q0_subcritical, lam 2.22: DOP853 escapes at t = 541 s): not stable
        ({"growth_rate": -1.1e-4, "growth_rate_stderr": 1.7e-5, "late_growth_rate": -3.2e-5,
          "late_growth_rate_stderr": 3.7e-6, "start_amplitude": 1.5, "initial_amplitude": 1.5,
          "settled_amplitude": 1.177, "peak_amplitude": 2.36, "envelope_spread": 0.03}, 1e-3, Label.UNDETERMINED),
        # a decay that stalled in its last half: approaching a cycle, not the equilibrium
        ({"growth_rate": -3e-3, "settled_amplitude": 0.5}, 0.1, Label.LIMIT_CYCLE),
        ({}, 0.1, Label.LIMIT_CYCLE),
        # flat, stationary, but neither moved from its start nor held still
        ({"settled_amplitude": 0.012, "peak_amplitude": 0.012, "growth_rate": 4e-4}, 0.1, Label.UNDETERMINED),
        # started near its cycle and held still: only the periodic orbit can tell it from
        # the equilibrium's slow decay on the boundary (certify)
        ({"settled_amplitude": 0.9, "initial_amplitude": 1.0, "start_amplitude": 1.0}, 0.1, Label.UNDETERMINED),
        ({"envelope_spread": 0.3}, 0.1, Label.UNDETERMINED),  # not stationary
        # still growing significantly in its last half
        ({"growth_rate": 0.0015, "late_growth_rate": 0.0015}, 0.1, Label.UNDETERMINED),
        # at rest away from the equilibrium, never crossing zero: a buckled state
        ({"crossings": 0, "final_speed": 1e-9}, 0.1, Label.DIVERGENCE),
        # ... but not in a run shorter than min_windows x 2 of its longest swing (4 x 2 x
        # 40,000 s: the heavy tip's slow mode looks at rest after 4000 s): extended
        ({"crossings": 0, "final_speed": 1e-9, "run_length": 4000.0, "swing_period": 40_000.0}, 0.1,
         Label.UNDETERMINED),
        ({"crossings": 0, "final_speed": 1e-9, "run_length": 320_000.0, "swing_period": 40_000.0}, 0.1,
         Label.DIVERGENCE),
        # a slow real mode (next to a divergence boundary) swings nothing: no bound
        ({"crossings": 0, "final_speed": 1e-9, "run_length": 400.0, "swing_period": np.nan}, 0.1,
         Label.DIVERGENCE),
        # undamped
        ({"settled_amplitude": 0.012, "peak_amplitude": 0.05}, 0.0, Label.NEUTRAL),
        ({"growth_rate": 0.02, "settled_amplitude": 0.5}, 0.0, Label.FLUTTER),
        ({"settled_amplitude": 0.2, "peak_amplitude": 0.8, "envelope_spread": 0.9}, 0.0, Label.FLUTTER),  # grew 80x
        # an undamped "decay" is modulation: never stable (issue 13, 1.)
        ({"growth_rate": -0.0045, "growth_rate_stderr": 1e-5, "late_growth_rate": -0.004,
          "late_growth_rate_stderr": 1e-5, "settled_amplitude": 0.012, "peak_amplitude": 0.05}, 0.0, Label.NEUTRAL),
    ],
)  # fmt: skip
def test_rules(overrides, mu, expected):
    labels = classify(_features(**overrides), np.array([mu]), np.array([1.0]), Thresholds())
    assert labels[0] is expected


def test_a_trend_counts_only_when_significant():
    """The same slope is a decay with a tight fit and nothing with a scattered one."""
    slope = {"growth_rate": -2e-3, "late_growth_rate": -2e-3, "settled_amplitude": 0.5, "start_amplitude": 1.0,
             "initial_amplitude": 1.0}  # fmt: skip
    tight = classify(_features(**slope, growth_rate_stderr=1e-4, late_growth_rate_stderr=1e-4),
                     np.array([0.1]), np.array([1.0]), Thresholds())  # fmt: skip
    loose = classify(_features(**slope, growth_rate_stderr=1e-3, late_growth_rate_stderr=1e-3),
                     np.array([0.1]), np.array([1.0]), Thresholds())  # fmt: skip
    assert tight[0] is Label.STABLE and loose[0] is not Label.STABLE


@settings(max_examples=200, deadline=None)
@given(
    growth=st.floats(-1.0, 1.0), stderr=st.floats(0.0, 1.0), late=st.floats(-1.0, 1.0),
    settled=st.floats(0.0, 10.0), peak=st.floats(0.0, 10.0), spread=st.floats(0.0, 1.0),
    crossings=st.integers(0, 100), speed=st.floats(0.0, 10.0),
)  # fmt: skip
def test_an_undamped_run_is_never_stable_nor_a_limit_cycle(growth, stderr, late, settled, peak, spread, crossings,
                                                          speed):  # fmt: skip
    """Time reversibility: without damping nothing attracts, whatever was measured."""
    feats = _features(growth_rate=growth, growth_rate_stderr=stderr, late_growth_rate=late,
                      late_growth_rate_stderr=stderr, settled_amplitude=settled, peak_amplitude=max(peak, settled),
                      envelope_spread=spread, crossings=crossings, final_speed=speed)  # fmt: skip
    label = classify(feats, np.array([0.0]), np.array([1.0]), Thresholds())[0]
    assert label in (Label.NEUTRAL, Label.FLUTTER, Label.UNDETERMINED)


def test_a_stable_periodic_orbit_certifies_and_an_unstable_one_does_not():
    labels = np.array([Label.UNDETERMINED, Label.LIMIT_CYCLE, Label.LIMIT_CYCLE, Label.STABLE], dtype=object)
    cycles = {"cycle_converged": np.array([True, True, False, True]), "floquet_max": np.array([0.5, 1.2, np.nan, 0.9])}
    candidates = np.ones(4, dtype=bool)
    after, certified = certify(labels, cycles, candidates, Thresholds())
    assert list(after) == [Label.LIMIT_CYCLE, Label.LIMIT_CYCLE, Label.LIMIT_CYCLE, Label.LIMIT_CYCLE]
    assert list(certified) == [True, False, False, True]
    # only damped, unescaped runs are candidates
    feats = {"settled_amplitude": np.array([1.0, 1.0]), "initial_amplitude": np.array([0.01, 0.01]),
             "escape_time": np.array([np.nan, np.nan]), "decay_time": np.array([np.nan, np.nan]),
             "growth_rate": np.array([np.nan, np.nan]), "late_growth_rate": np.array([np.nan, np.nan])}  # fmt: skip
    wanted = certification_candidates(np.array([Label.LIMIT_CYCLE] * 2, dtype=object), np.array([0.0, 0.1]), feats)
    assert list(wanted) == [False, True]
    # a stable run stopped as decayed needs no orbit; one that ran to its end may be on its way to one
    stable = np.array([Label.STABLE] * 2, dtype=object)
    feats["decay_time"] = np.array([120.0, np.nan])
    assert list(certification_candidates(stable, np.array([0.1, 0.1]), feats)) == [False, True]


def test_thresholds_are_dimensionless_in_c():
    """Scaling time by sqrt(c) scales growth rates by sqrt(c): labels must not move."""
    feats = _features(growth_rate=0.0008, late_growth_rate=0.0008, settled_amplitude=0.012)
    scaled = feats | {
        "growth_rate": feats["growth_rate"] * 2.0,
        "late_growth_rate": feats["late_growth_rate"] * 2.0,
        "growth_rate_stderr": feats["growth_rate_stderr"] * 2.0,
        "late_growth_rate_stderr": feats["late_growth_rate_stderr"] * 2.0,
        "final_speed": feats["final_speed"] * 2.0,
        "settled_duration": feats["settled_duration"] / 2,
    }
    a = classify(feats, np.array([0.0]), np.array([1.0]), Thresholds())
    b = classify(scaled, np.array([0.0]), np.array([4.0]), Thresholds())
    assert a[0] is b[0]


def test_every_label_has_a_meaning():
    assert set(LABEL_MEANINGS) == set(Label)
    assert LABELS == tuple(label.value for label in Label)
    assert all(label.meaning.endswith(".") or label.meaning.endswith(")") for label in Label)


@pytest.mark.parametrize(
    "bad",
    [
        {"growth_tol": 0.0},
        {"settle_fraction": 1.0},
        {"resolve_factor": 1.0},
        {"stationarity_tol": float("nan")},
    ],
)
def test_bad_thresholds_are_refused(bad):
    with pytest.raises(ValueError):
        Thresholds(**bad)


def test_an_uncertified_cycle_still_growing_is_undetermined_where_runs_are_certified():
    """unsettled_cycles: an uncertified limit cycle whose late envelope grows beyond
    3 standard errors (flat only by growth_tol) is undetermined; a certified one, or one
    with no significant late trend, keeps its label; other labels are untouched."""
    growing = {"late_growth_rate": np.array([5e-5, 5e-5, 5e-7, 5e-5, -5e-5]),
               "late_growth_rate_stderr": np.array([1e-6, 1e-6, 1e-6, 1e-6, 1e-6])}  # fmt: skip
    labels = np.array([Label.LIMIT_CYCLE, Label.LIMIT_CYCLE, Label.LIMIT_CYCLE, Label.STABLE, Label.LIMIT_CYCLE])
    certified = np.array([False, True, False, False, False])
    out = unsettled_cycles(labels, certified, growing, Thresholds())
    assert list(out) == [Label.UNDETERMINED, Label.LIMIT_CYCLE, Label.LIMIT_CYCLE, Label.STABLE, Label.LIMIT_CYCLE]
    assert labels[0] is Label.LIMIT_CYCLE  # not changed in place
