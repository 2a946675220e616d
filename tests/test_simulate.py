"""Batches to labelled features: paper cases, extension to t_max, agreement with
linear theory away from the boundary and with the spectral abscissa near it."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import dop853

from pipeline.analysis import linear
from pipeline.analysis.timestep import auto_step as _auto_step
from pipeline.classification.classify import Thresholds
from pipeline.models import get_model
from pipeline.study import cycle_status, simulate
from pipeline.study.config import SolverConfig
from pipeline.study.simulate import step_sizes as _step_sizes

CUBIC = get_model("ziegler", "cubic")
FEATURE_COLUMNS = simulate.feature_columns(CUBIC)


def run_batch(*args, **kwargs):
    return simulate.run_batch(CUBIC, *args, **kwargs)


def record_trajectory(*args, **kwargs):
    return simulate.record_trajectory(CUBIC, *args, **kwargs)


def step_sizes(*args, **kwargs):
    return _step_sizes(CUBIC, *args, **kwargs)


def auto_step(*args, **kwargs):
    return _auto_step(CUBIC, *args, **kwargs)


def flutter_load(mu):
    return linear.flutter_load(CUBIC, mu=mu)


def spectral_abscissa(params):
    return linear.spectral_abscissa(CUBIC, params)


def initial_state(n, q1_0, q2_0, v1_0=0.0, v2_0=0.0):
    return CUBIC.initial_state(n, q1_0=q1_0, q2_0=q2_0, v1_0=v1_0, v2_0=v2_0)


SOLVER = SolverConfig(t_end=400.0, t_max=1600.0, dt=None, engine="numpy")


@pytest.mark.slow  # > 1.5 s: the default run stays under 2 min on the 2-core machine
def test_paper_cases_decay_and_settle_on_a_limit_cycle():
    params = CUBIC.batch(lam=[1.0, 4.0], mu=[0.1, 2.0])
    out = run_batch(params, initial_state(2, 0.01, 0.01), SOLVER, Thresholds())
    assert list(out["label"]) == ["stable", "limit_cycle"]
    # lam = 1, mu = 0.1 decays at the rate of the least damped linear mode
    assert out["growth_rate"][0] == pytest.approx(spectral_abscissa(params)[0], rel=0.01)
    # lam = 4, mu = 2: the reference orbit (DOP853) over the last 10 % of the run
    t_end = out["t_end_used"][1]
    t_eval = np.linspace(0.9 * t_end, t_end, 20001)
    ref = dop853("cubic", params.take(slice(1, 2)), [0.01, 0.01, 0, 0], t_end, t_eval=t_eval)
    assert out["amplitude_q1"][1] == pytest.approx(np.abs(ref.y[0]).max(), rel=1e-3)
    assert out["amplitude_q2"][1] == pytest.approx(np.abs(ref.y[1]).max(), rel=1e-3)
    assert 1.2 < out["amplitude_q2"][1] < 1.6  # the paper's Figure 3: |q2| near 1.4 rad


def test_every_column_is_returned_with_its_length():
    params = CUBIC.batch(lam=[1.0, 2.0, 15.0], mu=0.1)
    out = run_batch(params, initial_state(3, 0.01, 0.01), SOLVER, Thresholds())
    for name in (*FEATURE_COLUMNS, "label", "t_end_used", "dt", "linear_abscissa"):
        assert out[name].shape == (3,), name


@pytest.mark.slow  # > 1.5 s: the default run stays under 2 min on the 2-core machine
def test_a_slow_clean_decay_is_decided_by_its_significance():
    """lam = 1.4, mu = 0.1 decays slowly (abscissa -1.4e-3 1/s: the envelope falls by
    only 25 % over the settled 200 s), but the fit's standard error is far smaller: a
    significant decay at the linear rate (issue 13, 4.). Stable once the envelope ended
    resolve_factor = 2 below its start: exp(-1.4e-3 t) = 1/2 at t = 495 s, so after the
    first extension to 800 s (lam = 1.0 decays at -0.05 1/s: at 400 s)."""
    params = CUBIC.batch(lam=[1.0, 1.4], mu=0.1)
    out = run_batch(params, initial_state(2, 0.01, 0.01), SOLVER, Thresholds())
    np.testing.assert_allclose(out["t_end_used"], [400.0, 800.0])
    assert list(out["label"]) == ["stable", "stable"]
    assert out["growth_rate"][1] == pytest.approx(spectral_abscissa(params)[1], rel=0.05)
    assert abs(out["growth_rate"][1]) > 3 * out["growth_rate_stderr"][1]


def test_a_run_creeping_to_a_small_cycle_is_extended_in_its_own_time_scale_and_certified():
    """Just above the boundary (mu = 0.05, lam = lam_cr + 0.035: growth 4e-4 1/s) the
    envelope still grows at t_max = 1600 s; it goes on for up to growth_times / 4e-4 s
    and ends on a stable cycle whose Floquet multipliers certify it."""
    lam = flutter_load(0.05)[0] + 0.035
    params = CUBIC.batch(lam=lam, mu=0.05)
    solver = SolverConfig(**{**SOLVER.__dict__, "engine": "auto", "growth_times": 20.0})
    out = run_batch(params, initial_state(1, 0.01, 0.01), solver, Thresholds())
    assert out["t_end_used"][0] > solver.t_max
    assert out["t_end_used"][0] <= simulate.run_length_limit(solver, out["linear_abscissa"], out["dt"])[0] + 1e-6
    assert out["label"][0] == "limit_cycle" and out["certified"][0]
    assert 0 < out["floquet_max"][0] < 1


def test_run_length_limit_is_growth_times_over_the_rate_within_the_step_budget():
    solver = SolverConfig(t_end=100.0, t_max=400.0, growth_times=20.0, max_steps=1_000_000)
    rates, dt = np.array([-1.0, 1e-3, 1e-5, 0.0]), np.full(4, 0.1)
    limit = simulate.run_length_limit(solver, rates, dt)
    np.testing.assert_allclose(limit, [400.0, 2e4, 1e5, 1e5])  # t_max, 20 / 1e-3, then 1e6 steps of 0.1 s
    off = simulate.run_length_limit(SolverConfig(t_end=100.0, t_max=400.0), rates, dt)
    np.testing.assert_allclose(off, 400.0)  # not asked for: t_max is the limit


@pytest.mark.slow  # 12-16 s: runs to the longest length, then the step check
def test_runs_still_undecided_at_the_limit_are_undetermined():
    """Just above the boundary from a start of 1e-9 rad: by t_max the envelope has
    grown by only 8 % (significant, not resolved) and lies far below any cycle, so
    neither a trend nor an orbit decides: undetermined at t_max."""
    lam = flutter_load(0.1)[0] + 0.01
    solver = SolverConfig(**{**SOLVER.__dict__, "t_max": 800.0})
    out = run_batch(CUBIC.batch(lam=lam, mu=0.1), initial_state(1, 1e-9, 1e-9), solver, Thresholds())
    assert out["label"][0] == "undetermined" and not out["certified"][0]
    assert out["t_end_used"][0] == pytest.approx(800.0)


@pytest.mark.slow  # 12-16 s: runs to the longest length, then the step check
def test_on_the_boundary_the_supercritical_equilibrium_decays_nonlinearly():
    """At lam = lam_cr exactly (Re s = 0 to rounding) the Hopf bifurcation is
    supercritical (l1 < 0), so the equilibrium still attracts, algebraically: the
    run's decay is significant (within its own time scale if needed) and no cycle is
    certified. It is not labelled stable: within the step budget the envelope has not
    ended resolve_factor below its start (the decay is algebraic), so it stays
    undetermined, the label of the boundary itself."""
    lam = flutter_load(0.1)[0]
    solver = SolverConfig(**{**SOLVER.__dict__, "t_max": 800.0, "max_steps": 20_000, "growth_times": 20.0})
    out = run_batch(CUBIC.batch(lam=lam, mu=0.1), initial_state(1, 0.01, 0.01), solver, Thresholds())
    assert out["label"][0] == "undetermined" and not out["certified"][0]
    assert out["growth_rate"][0] < -3 * out["growth_rate_stderr"][0]  # a significant, slow decay


def test_labels_agree_with_linear_theory_away_from_the_boundary():
    rng = np.random.default_rng(3)
    mu = rng.uniform(0.2, 2.0, 40)
    lam_cr = flutter_load(mu)
    offset = rng.choice([-1.0, 1.0], 40) * rng.uniform(0.3, 0.8, 40)
    params = CUBIC.batch(lam=np.clip(lam_cr + offset, 0.1, None), mu=mu)
    out = run_batch(params, initial_state(40, 0.01, 0.01), SOLVER, Thresholds())
    linear_stable = spectral_abscissa(params) < 0
    simulated_stable = out["label"] == "stable"
    np.testing.assert_array_equal(simulated_stable, linear_stable)
    assert not np.any(out["label"] == "undetermined")


@pytest.mark.slow
@pytest.mark.parametrize("mu", [0.02, 0.5])
def test_small_amplitude_growth_rate_is_the_spectral_abscissa_near_the_boundary(mu):
    lam = flutter_load(mu)[0] + np.array([-0.05, -0.01, 0.01, 0.05])
    params = CUBIC.batch(lam=lam, mu=mu)
    solver = SolverConfig(**{**SOLVER.__dict__, "t_end": 3000.0, "t_max": 3000.0})
    out = run_batch(params, initial_state(4, 1e-6, 1e-6), solver, Thresholds())
    abscissa = spectral_abscissa(params)
    np.testing.assert_allclose(out["growth_rate"], abscissa, rtol=0.03, atol=2e-6)


@pytest.mark.slow
def test_auto_step_keeps_the_growth_rate_within_tolerance_when_halved():
    """dt: auto must already be fine enough: halving it moves the measured growth
    rate by far less than the classifier's tolerance."""
    params = CUBIC.batch(lam=[1.0, 1.6, 4.0, 2.0], mu=[0.1, 0.5, 2.0, 1.0], c=[1.0, 1.0, 1.0, 4.0])
    thresholds = Thresholds()
    dt = auto_step(params, thresholds.growth_tol)
    y0 = initial_state(4, 0.01, 0.01)
    coarse = run_batch(params, y0, SolverConfig(**{**SOLVER.__dict__, "t_max": 400.0}), thresholds)
    assert np.all(coarse["dt"] == dt)
    # rerun with half the automatic step, per trajectory
    halved = {}
    for i in range(4):
        solver = SolverConfig(**{**SOLVER.__dict__, "t_max": 400.0, "dt": float(dt[i] / 2)})
        halved[i] = run_batch(params.take([i]), y0[:, [i]], solver, thresholds)
    for i in range(4):
        difference = abs(halved[i]["growth_rate"][0] - coarse["growth_rate"][i]) / np.sqrt(params.c[i])
        assert difference < 0.1 * thresholds.growth_tol
        assert halved[i]["label"][0] == coarse["label"][i]


def test_configured_step_is_used_as_given():
    params = CUBIC.batch(lam=[1.0, 2.0], mu=0.1)
    assert np.all(step_sizes(params, SolverConfig(dt=0.05), Thresholds()) == 0.05)


def test_recorded_trajectory_matches_dop853():
    params = CUBIC.batch(lam=4.0, mu=2.0)
    t, y = record_trajectory(params, initial_state(1, 0.01, 0.01), SOLVER, 50.0, 0.01)
    assert t[0] == 0 and t[-1] == pytest.approx(50.0)
    ref = dop853("cubic", params, [0.01, 0.01, 0, 0], 50.0, t_eval=t)
    np.testing.assert_allclose(y, ref.y.T, atol=1e-8)


@pytest.mark.slow
def test_stopping_decayed_runs_changes_no_label(monkeypatch):
    """Across the lam-mu plane (stable, cycles, flutter, undamped) the labels with
    decayed runs stopped early equal those of every run integrated to its end (the
    decay hold made endless); a good share of the stable runs does stop."""
    import pipeline.study.simulate as simulate

    lam, mu = np.meshgrid(np.linspace(0.5, 5.0, 16), np.linspace(0.0, 2.5, 10))
    params = CUBIC.batch(lam=lam.ravel(), mu=mu.ravel())
    y0 = initial_state(len(params), 0.01, 0.01)
    solver = SolverConfig(**{**SOLVER.__dict__, "engine": "auto", "t_end": 200.0, "t_max": 400.0})
    stopped = run_batch(params, y0, solver, Thresholds())
    monkeypatch.setattr(simulate, "DECAY_HOLD_PERIODS", np.inf)
    full = run_batch(params, y0, solver, Thresholds())
    assert np.all(np.isnan(full["decay_time"]))
    np.testing.assert_array_equal(stopped["label"], full["label"])
    decayed = np.isfinite(stopped["decay_time"])
    assert decayed.sum() >= 0.3 * (full["label"] == "stable").sum()
    assert np.all(stopped["label"][decayed] == "stable")
    assert np.all(stopped["decay_time"][decayed] < stopped["t_end_used"][decayed])
    # Their settled envelope is at or below the floor (rule 3 of the classifier) and
    # where it was fitted, its decay rate is that of the full run to within the
    # mixing of the two modes (fitted over an earlier stretch of the same decay).
    assert np.all(stopped["settled_amplitude"][decayed] <= 1e-6 * stopped["initial_amplitude"][decayed])
    fitted = decayed & np.isfinite(stopped["growth_rate"])
    assert fitted.sum() >= 0.8 * decayed.sum()
    np.testing.assert_allclose(stopped["growth_rate"][fitted], full["growth_rate"][fitted], rtol=0.25)


@pytest.mark.slow
def test_a_peak_between_steps_near_the_radius_is_checked_at_half_the_step():
    """Issue 13, 3.: the exact column at lam 6, mu 1.663, c 2.5, kappa 1.5, beta 0.5
    peaks at 2.5018 rad at t = 11.07 s (DOP853); with a 2.5 rad radius the auto step
    (0.099 s) sampled only 2.4976 and called a limit cycle what dt = 0.01 calls
    flutter. With the step's dense output and the step check the auto step agrees
    with the fine one, and the run is marked as checked."""
    exact = get_model("ziegler", "exact")
    params = exact.batch(lam=6.0, mu=1.663, c=2.5, kappa=1.5, beta=0.5)
    y0 = exact.initial_state(1, q1_0=0.01, q2_0=0.01)
    labels = {}
    for dt in (None, 0.01):
        solver = SolverConfig(t_end=400.0, t_max=1600.0, dt=dt, escape_radius=2.5, engine="auto")
        out = simulate.run_batch(exact, params, y0, solver, Thresholds())
        labels[dt] = out["label"][0]
        assert out["peak_amplitude"][0] == pytest.approx(2.5018, abs=3e-3) or out["label"][0] == "flutter"
    assert labels[None] == labels[0.01] == "flutter"
    assert out["step_checked"][0]


def test_certified_cycles_are_bit_identical_whatever_the_batch():
    """The orbit's numbers of a run do not depend on the runs beside it (the promise
    of the same numbers whatever the chunk size: numpy's pairwise sums once made the
    period differ in the last bits between batches)."""
    lam, mu = np.array([1.684, 2.4, 3.1, 1.75]), np.array([0.585, 1.0, 0.3, 0.1])
    params = CUBIC.batch(lam=lam, mu=mu)
    y0 = initial_state(4, 0.01, 0.01)
    solver = SolverConfig(**{**SOLVER.__dict__, "engine": "auto"})
    together = run_batch(params, y0, solver, Thresholds())
    assert together["certified"].sum() >= 3
    for i in range(4):
        alone = run_batch(params.take([i]), y0[:, [i]], solver, Thresholds())
        for name in ("cycle_period", "cycle_amplitude", "floquet_max", "growth_rate", "growth_rate_stderr"):
            np.testing.assert_array_equal(alone[name][0], together[name][i], err_msg=name)


def test_certification_can_be_switched_off():
    params = CUBIC.batch(lam=4.0, mu=2.0)
    solver = SolverConfig(**{**SOLVER.__dict__, "engine": "auto", "certify": False})
    out = run_batch(params, initial_state(1, 0.01, 0.01), solver, Thresholds())
    assert out["label"][0] == "limit_cycle" and not out["certified"][0] and np.isnan(out["floquet_max"][0])


def test_certification_is_skipped_beyond_the_runs_step_budget():
    """Shooting integrates each lane no longer than the run may be: with solver.max_steps
    below what the paper cycle's Newton takes per lane (16 flows x 500 steps = 8,000) the
    run keeps its label, uncertified, and says why (cycle_status 'too_long'); at
    exactly that budget it certifies ('converged')."""
    params = CUBIC.batch(lam=4.0, mu=2.0)
    y0 = initial_state(1, 0.01, 0.01)
    tight = SolverConfig(**{**SOLVER.__dict__, "engine": "auto", "max_steps": 7_999})
    out = run_batch(params, y0, tight, Thresholds())
    assert out["label"][0] == "limit_cycle" and not out["certified"][0] and np.isnan(out["cycle_period"][0])
    assert out["cycle_status"][0] == "too_long"
    roomy = SolverConfig(**{**SOLVER.__dict__, "engine": "auto", "max_steps": 8_000})
    out = run_batch(params, y0, roomy, Thresholds())
    assert out["label"][0] == "limit_cycle" and out["certified"][0] and 0 < out["floquet_max"][0] < 1
    assert out["cycle_status"][0] == "converged"


def test_a_run_no_orbit_can_decide_is_not_shot():
    """A fast decay at lam 1, mu 2 is no certification candidate: cycle_status
    'not_shot' (and with certification off, every run)."""
    params = CUBIC.batch(lam=1.0, mu=2.0)
    y0 = initial_state(1, 0.01, 0.01)
    solver = SolverConfig(**{**SOLVER.__dict__, "engine": "numpy", "t_end": 200.0})
    out = run_batch(params, y0, solver, Thresholds())
    assert out["label"][0] == "stable" and list(out["cycle_status"]) == ["not_shot"]
    off = run_batch(params, y0, SolverConfig(**{**solver.__dict__, "certify": False}), Thresholds())
    assert list(off["cycle_status"]) == ["not_shot"]


@pytest.mark.slow  # compiles the 3-link chain's kernels
def test_a_heavy_tips_slow_swing_is_not_taken_for_a_buckled_rest():
    """The 3-link cubic chain under a tip mass of 1e6 at lam 0.6, mu 0.1: every
    eigenvalue of its linearisation has Re s < 0 (the slowest oscillating mode, 40,000 s,
    decays at 8e-11 1/s), so nothing buckles. A run of 4000 s saw a tenth of that swing,
    no zero crossing and a slow speed, and was labelled divergence (rest away from q = 0);
    the rest rule now needs a run of 8 such swings: the run is extended and stays undecided."""
    chain = get_model("chain", "cubic", 3)
    params = chain.batch(lam=0.6, mu=0.1, tip_mass=1e6)
    assert linear.spectral_abscissa(chain, params)[0] < 0
    y0 = chain.initial_state(1, q1_0=0.01, q2_0=0.01, q3_0=0.01)
    solver = SolverConfig(t_end=1000.0, t_max=8000.0, dt=None, engine="auto", growth_times=20.0)
    out = simulate.run_batch(chain, params, y0, solver, Thresholds())
    assert out["label"][0] in ("stable", "undetermined")
    assert out["t_end_used"][0] > 3 * 40_000.0  # extended over the slow mode's swings


@pytest.mark.slow  # 1.1 s for the two
@pytest.mark.parametrize(("lam", "gamma", "mu"), [(0.0, 0.234, 0.5), (0.75, 0.3, 0.5), (0.0, 0.3, 2.0)])
def test_a_buckled_column_next_to_its_divergence_boundary_is_divergence(lam, gamma, mu):
    """Self-weight just past buckling (gamma 0.234 > (5 - sqrt 13)/6 = 0.2324 unloaded; lam
    0.75 just below the restabilisation 5 - 3 gamma - 1/gamma = 0.7667 at gamma 0.3): one
    small real eigenvalue > 0 beside a decaying oscillating pair, so the linear kind is
    divergence and the column comes to rest displaced. That slow real mode swings
    nothing: it must not hold the rest rule back (it did, for a 531 s 'period', and the
    runs ended undetermined at t_max); nor a nearly critically damped pair (gamma 0.3,
    mu 2: -0.413 +- 0.017i, whose 365 s 'swing' did the same)."""
    params = CUBIC.batch(lam=lam, mu=mu, gamma=gamma)
    s = linear.eigenvalues(CUBIC, params)[0]
    unstable = s[s.real > 0]
    assert unstable.size == 1 and unstable[0].imag == 0  # static: divergence
    out = run_batch(params, initial_state(1, 0.01, 0.01), SOLVER, Thresholds())
    assert out["label"][0] == "divergence"


def test_too_long_is_periodics_status_of_a_run_not_shot_for_its_cost():
    from pipeline.analysis.periodic import STATUSES

    assert simulate.TOO_LONG == cycle_status.TOO_LONG and simulate.TOO_LONG in STATUSES
    assert cycle_status.CYCLE_STATUSES == (simulate.NOT_SHOT, *STATUSES, simulate.COARSE)
    assert set(cycle_status.CYCLE_STATUS_MEANINGS) == set(cycle_status.CYCLE_STATUSES)


def test_an_orbit_whose_refinement_was_cut_says_so(monkeypatch):
    """find_cycles marks a converged orbit whose refinement stopped at refine_budget
    (refine_cut); the results say it (cycle_status 'converged_coarse', review 52: it read
    'converged'), and the certification itself is the orbit's, as before."""
    from pipeline.study import simulate

    real = simulate.find_cycles

    def cut(*args, **kwargs):
        found = real(*args, **kwargs)
        found["refine_cut"] = found["cycle_converged"].copy()
        return found

    monkeypatch.setattr(simulate, "find_cycles", cut)
    params = CUBIC.batch(lam=4.0, mu=2.0)
    solver = SolverConfig(**{**SOLVER.__dict__, "engine": "numpy"})
    out = run_batch(params, initial_state(1, 0.01, 0.01), solver, Thresholds())
    assert out["cycle_status"][0] == "converged_coarse" and out["certified"][0] and out["label"][0] == "limit_cycle"
