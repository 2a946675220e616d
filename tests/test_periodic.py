"""Tests of pipeline.analysis.periodic (certified limit cycles by shooting).

The references are independent of the module: scipy's DOP853 at rtol 1e-10 on
``model.derivative`` (the cycle reached by a long integration, its period from
successive upward q1 crossings, its amplitudes from the extrema events v_i = 0),
and the monodromy matrix from the variational equations integrated by DOP853 with
the Jacobian of ``model.derivative`` by central differences taken here.

No shipped model has a subcritical Hopf point (l1 < 0 at every point scanned: the
two-bar column cubic and exact over mu, kappa, beta, gamma; the chain with 2-4 links
over mu, tip mass, tip inertia, kappa, gamma, beta), so there is no unstable cycle
born at a Hopf point to find. The unstable cycle tested is the stable cycle of the
time-reversed flow: with w = -v, reversing time maps q'' = a(q, v) to q'' = a(q, -w),
and since the damping is the only odd term in the rates, that is the same model at
mu -> -mu. Its cycle is (q(-t), -v(-t)), with the same period and amplitudes and the
reciprocal Floquet multipliers.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pipeline.analysis import periodic
from pipeline.analysis.hopf import hopf_point
from pipeline.analysis.linear import flutter_load
from pipeline.analysis.periodic import (
    STATUSES,
    CycleSettings,
    _halvings,
    _hermite_peaks,
    find_cycles,
    shooting_steps,
)
from pipeline.models import get_model

RTOL, ATOL = 1e-10, 1e-12
#: The paper's limit-cycle case (model.md).
PAPER_CYCLE = {"lam": 4.0, "mu": 2.0, "c": 1.0, "kappa": 1.0, "beta": 1.0, "gamma": 0.0}
#: A weakly damped cycle whose multipliers are all moderate (for the reversed flow).
MODERATE_CYCLE = {"lam": 2.5, "mu": 0.3}
FD_JACOBIAN_STEP = 1e-5


def _field(model, params):
    return lambda t, y: model.derivative(params, y[:, None])[:, 0]


def _jacobian(model, params, y: np.ndarray) -> np.ndarray:
    """d f / d y at y by central differences of model.derivative (one batched call)."""
    dim = y.size
    step = FD_JACOBIAN_STEP * np.eye(dim)
    columns = np.concatenate([y[:, None] + step, y[:, None] - step], axis=1)
    values = model.derivative(params.take(np.zeros(2 * dim, dtype=int)), columns)
    return (values[:, :dim] - values[:, dim:]) / (2 * FD_JACOBIAN_STEP)


def reference_cycle(model, point: dict, y0: np.ndarray, t_end: float) -> dict:
    """The attracting cycle by DOP853: integrate to t_end, then one period from the last
    upward q1 crossing with the variational equations and the extrema events."""
    params = model.batch(1, **point)
    field = _field(model, params)

    def upward(t, y):
        return y[0]

    upward.direction = 1
    run = solve_ivp(field, (0.0, t_end), y0, method="DOP853", rtol=RTOL, atol=ATOL, events=upward)
    crossings = run.t_events[0]
    period = crossings[-1] - crossings[-2]
    start = run.y_events[0][-1]
    dim, dof = start.size, model.n_dof

    def variational(t, z):
        y, phi = z[:dim], z[dim:].reshape(dim, dim)
        return np.concatenate([field(t, y), (_jacobian(model, params, y) @ phi).ravel()])

    extrema = [lambda t, z, i=i: z[dof + i] for i in range(dof)]
    one = solve_ivp(
        variational,
        (0.0, period),
        np.concatenate([start, np.eye(dim).ravel()]),
        method="DOP853",
        rtol=RTOL,
        atol=ATOL,
        events=extrema,
    )
    amplitudes = [max(np.abs(one.y_events[i][:, i]).max(), abs(start[i])) for i in range(dof)]
    multipliers = np.linalg.eigvals(one.y[dim:, -1].reshape(dim, dim))
    nontrivial = np.delete(multipliers, np.argmin(np.abs(multipliers - 1.0)))
    return {
        "period": period,
        "start": start,
        "amplitudes": np.array(amplitudes),
        "multipliers": nontrivial,
        "floquet_max": np.abs(nontrivial).max(),
        "return_error": np.abs(one.y[:dim, -1] - start).max(),
    }


@pytest.fixture(scope="module")
def ziegler():
    return get_model(name="ziegler")


@pytest.fixture(scope="module")
def paper_reference(ziegler):
    return reference_cycle(ziegler, PAPER_CYCLE, np.array([0.01, 0.01, 0.0, 0.0]), 450.0)


@pytest.fixture(scope="module")
def paper_cycle(ziegler):
    params = ziegler.batch(1, **PAPER_CYCLE)
    y0 = ziegler.initial_state(1, q1_0=0.01, q2_0=0.01)
    return find_cycles(ziegler, params, y0, np.array([np.nan]))


@pytest.mark.slow  # > 1.5 s: the default run stays under 2 min on the 2-core machine
def test_paper_cycle_matches_dop853(paper_cycle, paper_reference):
    result, ref = paper_cycle, paper_reference
    assert ref["return_error"] < 1e-7  # the reference itself closed
    assert result["cycle_status"][0] == "converged"
    assert result["cycle_converged"][0] and result["cycle_stable"][0]
    assert result["cycle_period"][0] == pytest.approx(ref["period"], rel=1e-6)
    assert result["cycle_amplitude_q1"][0] == pytest.approx(ref["amplitudes"][0], abs=1e-5)
    assert result["cycle_amplitude_q2"][0] == pytest.approx(ref["amplitudes"][1], abs=1e-5)
    assert result["floquet_max"][0] == pytest.approx(ref["floquet_max"], abs=1e-5)
    assert result["floquet_trivial_error"][0] < 1e-6
    assert result["cycle_residual"][0] < CycleSettings().tolerance


def test_paper_cycle_start_closes_under_dop853(ziegler, paper_cycle):
    """The orbit point returned, integrated one returned period by DOP853, comes back."""
    params = ziegler.batch(1, **PAPER_CYCLE)
    y0 = np.array([paper_cycle[f"cycle_start_{name}"][0] for name in ziegler.state_names])
    run = solve_ivp(
        _field(ziegler, params), (0.0, paper_cycle["cycle_period"][0]), y0, method="DOP853", rtol=RTOL, atol=ATOL
    )
    assert np.abs(run.y[:, -1] - y0).max() < 1e-7


def test_stable_case_is_not_a_cycle(ziegler):
    """lam = 1, mu = 0.1 (the paper's stable case, below lam_cr = 41/28 + mu^2/2) decays."""
    params = ziegler.batch(2, lam=1.0, mu=0.1)
    y0 = ziegler.initial_state(2, q1_0=np.array([0.01, 1e-9]), q2_0=np.array([0.01, 1e-9]))
    result = find_cycles(ziegler, params, y0, np.array([np.nan, 6.0]))
    assert not result["cycle_converged"].any()
    assert not result["cycle_stable"].any()
    assert result["cycle_status"][0] == "decaying"  # at the linear rate: in the equilibrium's basin
    assert result["cycle_status"][1] == "equilibrium"  # started below the amplitude floor
    assert np.isnan(result["cycle_period"]).all() and np.isnan(result["floquet_max"]).all()


def test_small_cycles_next_to_the_hopf_point(ziegler):
    """Just above lam_cr the cycle is small, weakly attracting and creeps: its amplitude
    tends to the normal form's prediction (Kuznetsov's l1, pipeline.analysis.hopf) with an
    O(lam - lam_cr) relative error, and its nontrivial multiplier to exp(-2 T slope d)."""
    mu = 0.5
    hopf = hopf_point(ziegler, mu=mu)
    excess = np.array([1e-4, 1e-3])
    params = ziegler.batch(2, lam=hopf.lam_cr + excess, mu=mu)
    y0 = ziegler.initial_state(2, q1_0=0.01, q2_0=0.01)  # below both cycles: the runs grow slowly
    result = find_cycles(ziegler, params, y0, np.array([np.nan, np.nan]))
    assert (result["cycle_status"] == "converged").all() and result["cycle_stable"].all()
    errors = []
    for i, coeff in enumerate(hopf.amplitude_coeffs):
        ratio = result[f"cycle_amplitude_q{i + 1}"] / (coeff * np.sqrt(excess))
        errors.append(np.abs(ratio - 1))
        assert np.abs(ratio - 1).max() < 2e-3
    assert 3 < errors[0][1] / errors[0][0] < 30  # the error is O(d)
    period = 2 * np.pi / hopf.omega
    np.testing.assert_allclose(result["cycle_period"], period, rtol=1e-2)
    expected = np.exp(-2 * hopf.growth_rate_slope * excess * period)
    np.testing.assert_allclose(1 - result["floquet_max"], 1 - expected, rtol=2e-2)


def test_unstable_cycle_of_the_reversed_flow(ziegler):
    """The reversed flow (mu -> -mu) has the cycle (q, -v), unstable, with multipliers 1 / lambda."""
    forward = reference_cycle(ziegler, MODERATE_CYCLE, np.array([0.01, 0.01, 0.0, 0.0]), 250.0)
    reversed_point = dict(MODERATE_CYCLE, mu=-MODERATE_CYCLE["mu"])
    dof = ziegler.n_dof
    start = forward["start"].copy()
    start[dof:] *= -1.0
    start[:dof] *= 1.0 + 1e-4  # a little off the orbit
    settings = CycleSettings(settle_periods=0.0)
    result = find_cycles(
        ziegler,
        ziegler.batch(1, **reversed_point),
        start[:, None],
        np.array([forward["period"] * 1.001]),
        settings=settings,
    )
    assert result["cycle_status"][0] == "converged"
    assert result["cycle_period"][0] == pytest.approx(forward["period"], rel=1e-6)
    assert result["cycle_amplitude_q1"][0] == pytest.approx(forward["amplitudes"][0], abs=1e-5)
    expected = 1.0 / np.abs(forward["multipliers"]).min()
    assert result["floquet_max"][0] == pytest.approx(expected, rel=1e-4)
    assert result["floquet_max"][0] > 1.0
    assert not result["cycle_stable"][0]


@pytest.mark.slow  # > 1.5 s: the default run stays under 2 min on the 2-core machine
@pytest.mark.parametrize("engine", ["numpy", "numba"])
def test_batched_equals_one_by_one(ziegler, engine):
    """A batch of different runs gives each run's own answer (nothing leaks across runs),
    in numpy and through the compiled flow."""
    if engine == "numba":
        pytest.importorskip("numba")
    lam = np.array([4.0, 1.0, 2.5, 3.0])
    mu = np.array([2.0, 0.1, 1.0, 1.5])
    q0 = np.array([0.5, 0.01, 0.3, 0.2])
    guess = np.array([np.nan, np.nan, 11.0, np.nan])
    params = ziegler.batch(4, lam=lam, mu=mu)
    y0 = ziegler.initial_state(4, q1_0=q0, q2_0=q0)
    settings = CycleSettings(steps_per_period=200, settle_rounds=3, max_iterations=6)
    batch = find_cycles(ziegler, params, y0, guess, settings=settings, engine=engine)
    for i in range(4):
        one = find_cycles(ziegler, params.take([i]), y0[:, [i]], guess[[i]], settings=settings, engine=engine)
        assert one["cycle_status"][0] == batch["cycle_status"][i]
        if not one["cycle_converged"][0]:
            continue  # a wandering Newton amplifies rounding; only the outcome is compared
        for key, column in batch.items():
            if column.dtype.kind == "f":
                # equal to rounding (numpy's vector paths round a little differently from its
                # scalar ones; floquet_trivial_error is itself a rounding-level number)
                np.testing.assert_allclose(one[key][0], column[i], rtol=1e-9, atol=1e-9, err_msg=key)
            else:
                assert one[key][0] == column[i], key
    assert batch["cycle_converged"][[0, 2, 3]].all() and not batch["cycle_converged"][1]


@pytest.mark.slow  # > 1.5 s: the default run stays under 2 min on the 2-core machine
@pytest.mark.parametrize("engine", ["numpy", "numba"])
def test_chain_cycle_converges_and_closes(engine):
    """The 3-link chain 30 % above its damped flutter load has a stable cycle; its orbit
    point returns under DOP853 after the period found (numpy, and the compiled flow)."""
    if engine == "numba":
        pytest.importorskip("numba")
    chain = get_model(name="chain", n_links=3)
    mu = 0.5
    lam = 1.3 * float(flutter_load(chain, mu=mu)[0])
    params = chain.batch(1, lam=lam, mu=mu)
    y0 = chain.initial_state(1, q1_0=0.01)
    result = find_cycles(chain, params, y0, np.array([np.nan]), engine=engine)
    assert result["cycle_status"][0] == "converged"
    assert result["cycle_stable"][0]
    assert result["floquet_trivial_error"][0] < 1e-6
    start = np.array([result[f"cycle_start_{name}"][0] for name in chain.state_names])
    run = solve_ivp(
        _field(chain, params), (0.0, result["cycle_period"][0]), start, method="DOP853", rtol=RTOL, atol=ATOL
    )
    assert np.abs(run.y[:, -1] - start).max() < 1e-6
    for i in range(chain.n_dof):  # the amplitude bounds every sample of the DOP853 orbit
        assert np.abs(run.y[i]).max() <= result[f"cycle_amplitude_q{i + 1}"][0] + 1e-6


def test_hermite_peaks_of_a_sine():
    """max/min of sin(t) sampled 16 times per period: the cubic Hermite error is O(h^4)."""
    steps = 16
    t = np.linspace(0.3, 0.3 + 2 * np.pi, steps + 1)
    q, v = np.sin(t)[:, None, None], np.cos(t)[:, None, None]
    high, low = _hermite_peaks(q, v, np.array([t[1] - t[0]]))
    assert high[0, 0] == pytest.approx(1.0, abs=2e-4) and low[0, 0] == pytest.approx(-1.0, abs=2e-4)
    assert high[0, 0] > np.sin(t).max()  # better than the samples


def test_bad_input_and_settings(ziegler):
    with pytest.raises(ValueError, match="steps_per_period"):
        CycleSettings(steps_per_period=0)
    with pytest.raises(ValueError, match="period_range"):
        CycleSettings(period_range=1.0)
    params = ziegler.batch(2, lam=4.0, mu=2.0)
    with pytest.raises(ValueError, match="y_start"):
        find_cycles(ziegler, params, np.zeros((4, 3)), np.array([10.0, 10.0]))
    y0 = np.array([[np.nan, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    result = find_cycles(ziegler, params, y0, np.array([10.0, np.nan]))
    assert list(result["cycle_status"]) == ["failed", "equilibrium"]
    assert set(result["cycle_status"]) <= set(STATUSES)


def _newton_steps(period: float, fastest: float, settings: CycleSettings) -> int:
    """The shooting's cost per lane as its settings state it: steps_per_period doubled
    until fastest x h <= max_step_rate, over max_iterations + 1 flows."""
    steps = settings.steps_per_period
    while fastest * period / steps > settings.max_step_rate:
        steps *= 2
    return (settings.max_iterations + 1) * steps


def test_shooting_steps_is_what_newton_integrates(ziegler):
    settings = CycleSettings()
    for period, fastest in ((10.8, 3.0), (10.8, 30.0), (39270.0, 5.6), (1.0, 0.0)):
        expected = _newton_steps(period, fastest, settings)
        assert shooting_steps(np.array([period]), np.array([fastest]), settings)[0] == expected
    # The heavy-tip chain of the issue: 2 ** 10 doublings of 500 steps, 16 flows per lane.
    assert _newton_steps(39270.0, 5.6, settings) == 16 * 500 * 2**10


def test_a_run_beyond_the_step_budget_is_not_shot(ziegler, paper_cycle):
    """The paper's cycle (T = 10.8 s) from the start state: with a budget one step short
    of its Newton it is 'too_long' (not shot, NaN columns); with exactly its Newton's
    steps it converges to the same orbit as without a budget."""
    params = ziegler.batch(1, **PAPER_CYCLE)
    y0 = ziegler.initial_state(1, q1_0=0.01, q2_0=0.01)
    settings = CycleSettings()
    fastest = np.abs(np.linalg.eigvals(ziegler.jacobian(params))).max(axis=1)
    need = shooting_steps(paper_cycle["cycle_period"], fastest, settings)[0]
    assert need == _newton_steps(paper_cycle["cycle_period"][0], fastest[0], settings)
    short = find_cycles(ziegler, params, y0, np.array([np.nan]), settings=CycleSettings(step_budget=need - 1))
    assert short["cycle_status"][0] == "too_long" and not short["cycle_converged"][0]
    assert np.isnan(short["cycle_period"][0]) and short["iterations"][0] == 0
    enough = find_cycles(ziegler, params, y0, np.array([np.nan]), settings=CycleSettings(step_budget=need))
    assert enough["cycle_status"][0] == "converged"
    assert enough["cycle_period"][0] == paper_cycle["cycle_period"][0]
    with pytest.raises(ValueError, match="step_budget"):
        CycleSettings(step_budget=0)


@pytest.mark.slow  # 2-3 s: four shootings with refinement
def test_the_refinement_is_bounded_by_its_own_budget(ziegler):
    """A coarse map (64 steps per period, refined to 1e-9). With a step budget of 1.5 x
    its Newton's steps per lane the orbit converges; its refinement's first doubling
    would integrate about 2 x those steps per lane, beyond refine_budget (by default
    step_budget's): it is not taken, the orbit is the unrefined one bit for bit, still
    converged, and refine_cut marks it. refine_budget inf refines it as without any
    budget; a budget of exactly the first doubling's Newton takes that doubling."""
    params = ziegler.batch(1, **PAPER_CYCLE)
    y0 = ziegler.initial_state(1, q1_0=0.01, q2_0=0.01)
    coarse = {"refine_tolerance": 1e-9, "steps_per_period": 64, "max_step_rate": 10.0}

    def shoot(**settings):
        return find_cycles(ziegler, params, y0, np.array([np.nan]), settings=CycleSettings(**coarse, **settings))

    free, unrefined = shoot(), shoot(refinements=0)
    assert unrefined["cycle_period"][0] != free["cycle_period"][0]  # the refinement moves it
    assert not free["refine_cut"][0] and not unrefined["refine_cut"][0]
    fastest = np.abs(np.linalg.eigvals(ziegler.jacobian(params))).max(axis=1)
    need = shooting_steps(free["cycle_period"], fastest, CycleSettings(**coarse))[0]
    assert need == _newton_steps(free["cycle_period"][0], fastest[0], CycleSettings(**coarse))
    cut = shoot(step_budget=1.5 * need)
    assert cut["cycle_converged"][0] and cut["refine_cut"][0]
    for name in ("cycle_period", "cycle_start_q1", "floquet_max", "cycle_stable"):
        assert cut[name][0] == unrefined[name][0], name
    unbounded = shoot(step_budget=1.5 * need, refine_budget=math.inf)
    assert not unbounded["refine_cut"][0] and unbounded["cycle_period"][0] == free["cycle_period"][0]
    finer = CycleSettings(**{**coarse, "steps_per_period": 128})
    first = _newton_steps(unrefined["cycle_period"][0], fastest[0], finer)
    once = shoot(step_budget=1.5 * need, refine_budget=first)
    assert once["cycle_converged"][0] and once["cycle_period"][0] != unrefined["cycle_period"][0]
    with pytest.raises(ValueError, match="refine_budget"):
        CycleSettings(refine_budget=0)


def test_a_subset_s_eigenvalues_are_the_batch_s_rows_bit_for_bit(ziegler):
    """find_cycles computes its runs' eigenvalues once and takes the rows of a subset
    (the settled runs, the refined orbits) instead of recomputing them: equal bit for
    bit because LAPACK solves matrix by matrix; and one find_cycles call with a step
    budget and unknown periods computes them once (three times before)."""
    rng = np.random.default_rng(16)
    params = ziegler.batch(64, lam=rng.uniform(0.5, 5.0, 64), mu=rng.uniform(0.0, 2.5, 64), c=1.0)
    whole = periodic._spectrum(ziegler, params)
    subset = np.sort(rng.choice(64, 17, replace=False))
    assert np.array_equal(periodic._spectrum(ziegler, params.take(subset)), whole[subset])
    calls = []
    original = periodic._spectrum

    def counted(model, batch):
        calls.append(len(batch))
        return original(model, batch)

    runs = ziegler.batch(1, **PAPER_CYCLE)
    y0 = ziegler.initial_state(1, q1_0=0.01, q2_0=0.01)
    settings = CycleSettings(step_budget=1e9, max_iterations=1, settle_rounds=1)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(periodic, "_spectrum", counted)
        find_cycles(ziegler, runs, y0, np.array([np.nan]), settings=settings)
    assert calls == [1]


def test_escaping_run_fails_quietly(ziegler):
    """Started past the cubic model's det M = 0 (|q1 - q2| = 2.34 rad) the run blows up:
    'failed', NaN columns, and no RuntimeWarning (an error under this suite's settings)."""
    params = ziegler.batch(1, **PAPER_CYCLE)
    result = find_cycles(ziegler, params, ziegler.initial_state(1, q1_0=0.0, q2_0=3.0), np.array([10.8]))
    assert result["cycle_status"][0] == "failed"
    assert np.isnan(result["cycle_period"][0]) and not result["cycle_stable"][0]


@pytest.mark.slow
def test_batch_of_cycles_matches_dop853(ziegler):
    """A batch of 12 points above the damped flutter load (lam_cr = 41/28 + mu^2 / 2),
    started off the cycle with no period guess, against DOP853 point by point."""
    rng = np.random.default_rng(7)
    mu = rng.uniform(0.3, 1.5, 12)
    lam = 41 / 28 + mu**2 / 2 + rng.uniform(0.3, 2.0, 12)
    params = ziegler.batch(12, lam=lam, mu=mu)
    result = find_cycles(ziegler, params, ziegler.initial_state(12, q1_0=0.3, q2_0=0.5), np.full(12, np.nan))
    assert result["cycle_converged"].all() and result["cycle_stable"].all()
    for i in range(12):
        ref = reference_cycle(ziegler, {"lam": lam[i], "mu": mu[i]}, np.array([0.3, 0.5, 0.0, 0.0]), 600.0)
        assert result["cycle_period"][i] == pytest.approx(ref["period"], rel=1e-6)
        assert result["cycle_amplitude_q1"][i] == pytest.approx(ref["amplitudes"][0], abs=1e-5)
        assert result["cycle_amplitude_q2"][i] == pytest.approx(ref["amplitudes"][1], abs=1e-5)
        assert result["floquet_max"][i] == pytest.approx(ref["floquet_max"], abs=1e-5)


def reference_shooting(model, point: dict, y0: np.ndarray, period: float, iterations: int = 8) -> dict:
    """A periodic orbit by Newton shooting on DOP853 (rtol 1e-11) with the monodromy
    from the variational equations (the Jacobian by central differences of
    model.derivative): independent of periodic.py's RK4 map and difference lanes.
    From (y0, period), with the phase condition (y - y0) . f(y0) = 0."""
    params = model.batch(1, **point)
    field = _field(model, params)
    dim = y0.size

    def variational(t, z):
        y, phi = z[:dim], z[dim:].reshape(dim, dim)
        return np.concatenate([field(t, y), (_jacobian(model, params, y) @ phi).ravel()])

    y, T, f0 = y0.astype(float).copy(), float(period), field(0.0, y0)
    for _ in range(iterations):
        z0 = np.concatenate([y, np.eye(dim).ravel()])
        run = solve_ivp(variational, (0.0, T), z0, method="DOP853", rtol=1e-11, atol=1e-13)
        end, monodromy = run.y[:dim, -1], run.y[dim:, -1].reshape(dim, dim)
        mismatch = end - y
        if np.abs(mismatch).max() < 1e-10:
            break
        newton = np.zeros((dim + 1, dim + 1))
        newton[:dim, :dim] = monodromy - np.eye(dim)
        newton[:dim, dim] = field(0.0, end)
        newton[dim, :dim] = f0
        step = np.linalg.solve(newton, -np.concatenate([mismatch, [(y - y0) @ f0]]))
        y, T = y + step[:dim], T + step[dim]
    dof = dim // 2
    extrema = [lambda t, z, i=i: z[dof + i] for i in range(dof)]
    one = solve_ivp(field, (0.0, T), y, method="DOP853", rtol=1e-11, atol=1e-13, events=extrema)
    amplitudes = [max(np.abs(one.y_events[i][:, i]).max(), abs(y[i])) for i in range(dof)]
    multipliers = np.linalg.eigvals(monodromy)
    nontrivial = np.delete(multipliers, np.argmin(np.abs(multipliers - 1.0)))
    return {"period": T, "amplitudes": np.array(amplitudes), "floquet_max": np.abs(nontrivial).max(),
            "return_error": np.abs(mismatch).max()}  # fmt: skip


def test_a_third_of_the_period_is_recognised_by_the_first_return(ziegler, paper_reference):
    """A period guess of T / 3 (what q1's mean crossings gave on the 5-link chain's large
    cycles, whose q1 crosses three times per period): the first return of the whole
    state finds T, and Newton the DOP853 orbit; without the search it does not."""
    params = ziegler.batch(1, **PAPER_CYCLE)
    start = paper_reference["start"][:, None] * (1 + 1e-3)
    guess = np.array([paper_reference["period"] / 3])
    settings = CycleSettings(settle_periods=0.0, max_iterations=6)
    found = find_cycles(ziegler, params, start, guess, settings=settings)
    assert found["cycle_status"][0] == "converged"
    assert found["cycle_period"][0] == pytest.approx(paper_reference["period"], rel=1e-6)
    plain = find_cycles(ziegler, params, start, guess, settings=dataclasses.replace(settings, recurrence_periods=0))
    assert not (plain["cycle_converged"][0] and abs(plain["cycle_period"][0] / paper_reference["period"] - 1) < 1e-3)


def test_halvings_take_the_longest_step_that_decreases_the_residual():
    """Backtracking on phi = 0 (the residual is |y| / size): from y0 = 1 a step of -4
    overshoots to -3; half of it (-1) does not decrease the residual, a quarter (0) does."""
    y0, step = np.ones((2, 2)), np.array([[-4.0, -1.6], [-4.0, -1.6], [0.0, 0.0]])
    fraction = _halvings(
        lambda where, y, t: np.zeros_like(y),
        y0,
        np.array([1.0, 1.0]),
        step,
        np.array([1.0, 1.0]),
        np.array([1.0, 1.0]),
        np.array([1.0, 1.0]),
        CycleSettings(),
    )
    np.testing.assert_array_equal(fraction, [0.25, 0.5])  # -1.6 / 2 = -0.8: |0.2| < 1 at once


#: The two-link exact chain of configs/lambda_q0_subcritical.yaml (tip mass 10) at lam
#: 2.20: its large stable cycle (1.2 rad; a start near it from a DOP853 run of 2400 s).
TIP_MASS_CHAIN = {"mu": 0.005656854249492381, "eta": 0.017677669529663688, "tip_mass": 10.0, "lam": 2.20}
TIP_MASS_START = np.array([1.11320675e-13, -1.17884074e-01, 6.01428209e-01, -7.51979665e-01])
#: The 5-link cubic chain of configs/chain_lambda_mu.yaml at lam 0.82, mu 0.6: a start
#: near its 1.74 rad cycle (period 34.5 s, three crossings of q1 per period).
CHAIN5_POINT = {"lam": 0.82, "mu": 0.6}
CHAIN5_START = np.array([-0.0022553303, -0.2278462899, -0.6068304159, -0.9531493091, -1.1105932978,
                         0.0303769338, 0.1308369417, 0.2566034818, 0.3402991471, 0.3627486129])  # fmt: skip


@pytest.mark.slow
def test_large_cycle_of_the_tip_mass_chain_matches_dop853_shooting():
    """The exact two-link chain's large cycle: converged and stable, period, amplitudes
    and floquet_max against DOP853 shooting (at 500 RK4 steps the orbit was 4e-3 rad
    off; the refinement doubles the steps until the orbit returns under the finer map)."""
    chain = get_model(name="chain", n_links=2, variant="exact")
    ref = reference_shooting(chain, TIP_MASS_CHAIN, TIP_MASS_START, 28.8946)
    assert ref["return_error"] < 1e-9
    start = (TIP_MASS_START * (1 + 1e-3))[:, None]
    found = find_cycles(chain, chain.batch(1, **TIP_MASS_CHAIN), start, np.array([28.9]),
                        settings=CycleSettings(settle_periods=0.0))  # fmt: skip
    assert found["cycle_status"][0] == "converged" and found["cycle_stable"][0]
    assert found["cycle_period"][0] == pytest.approx(ref["period"], rel=1e-6)
    assert found["cycle_amplitude_q1"][0] == pytest.approx(ref["amplitudes"][0], abs=2e-5)
    assert found["cycle_amplitude_q2"][0] == pytest.approx(ref["amplitudes"][1], abs=2e-5)
    assert found["floquet_max"][0] == pytest.approx(ref["floquet_max"], abs=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["numpy", "numba"])
def test_large_cycle_of_the_five_link_chain_matches_dop853_shooting(engine):
    """A 1.74 rad cycle of the 5-link chain (issue 13: Newton diverged on these) from a
    period guess of a third of its period: converged, stable, against DOP853 shooting
    (numpy, and the compiled flow)."""
    if engine == "numba":
        pytest.importorskip("numba")
    chain = get_model(name="chain", n_links=5, variant="cubic")
    ref = reference_shooting(chain, CHAIN5_POINT, CHAIN5_START, 34.4809)
    assert ref["return_error"] < 1e-9
    start = (CHAIN5_START * (1 + 1e-3))[:, None]
    found = find_cycles(chain, chain.batch(1, **CHAIN5_POINT), start, np.array([11.4936]),
                        settings=CycleSettings(settle_periods=0.0), engine=engine)  # fmt: skip
    assert found["cycle_status"][0] == "converged" and found["cycle_stable"][0]
    assert found["cycle_period"][0] == pytest.approx(ref["period"], rel=1e-6)
    amplitudes = np.array([found[f"cycle_amplitude_q{i + 1}"][0] for i in range(chain.n_dof)])
    np.testing.assert_allclose(amplitudes, ref["amplitudes"], atol=2e-5)
    assert found["floquet_max"][0] == pytest.approx(ref["floquet_max"], abs=1e-4)


# ------------------------------------------------------------------ the compiled flow

#: Two-bar points for the engines' comparison: the paper's cycle, a weakly damped and
#: a strongly damped cycle, and the paper's stable case (decays).
ENGINE_POINTS = {"lam": np.array([4.0, 2.5, 3.0, 1.0]), "mu": np.array([2.0, 0.3, 1.0, 0.1])}


@pytest.fixture(scope="module")
def both_engines(ziegler):
    """find_cycles on ENGINE_POINTS from a large start, no period guess (settling,
    first return, Newton, refinement: every integration of the module), by each engine."""
    pytest.importorskip("numba")
    fixed = {name: PAPER_CYCLE[name] for name in ("c", "kappa", "beta", "gamma")}
    params = ziegler.batch(4, **ENGINE_POINTS, **fixed)
    y0 = ziegler.initial_state(4, q1_0=0.3, q2_0=0.3)
    guess = np.full(4, np.nan)
    return {engine: find_cycles(ziegler, params, y0, guess, engine=engine) for engine in ("numpy", "numba")}


def test_compiled_flow_gives_the_numpy_cycles(both_engines):
    """The same outcome per run, and the certified cycles' period, amplitudes and
    orbit point to 10 x the shooting's tolerance, floquet_max to its stability margin."""
    ref, got = both_engines["numpy"], both_engines["numba"]
    np.testing.assert_array_equal(got["cycle_status"], ref["cycle_status"])
    np.testing.assert_array_equal(got["cycle_stable"], ref["cycle_stable"])
    assert list(ref["cycle_status"]) == ["converged"] * 3 + ["decaying"]
    tolerance = 10 * CycleSettings().tolerance
    np.testing.assert_allclose(got["cycle_period"], ref["cycle_period"], rtol=tolerance)
    for name in ("cycle_amplitude_q1", "cycle_amplitude_q2", "cycle_start_q1", "cycle_start_v2"):
        np.testing.assert_allclose(got[name], ref[name], rtol=0, atol=tolerance, err_msg=name)
    np.testing.assert_allclose(got["floquet_max"], ref["floquet_max"], rtol=0, atol=CycleSettings().stability_margin)
    assert (got["floquet_trivial_error"][:3] < 1e-6).all()


def test_compiled_flow_cycle_matches_dop853(both_engines, paper_reference):
    """Independent of either engine: the paper's cycle found through the compiled flow
    against DOP853 (period, amplitudes, floquet_max), as the numpy path's test."""
    got = both_engines["numba"]
    assert got["cycle_period"][0] == pytest.approx(paper_reference["period"], rel=1e-6)
    assert got["cycle_amplitude_q1"][0] == pytest.approx(paper_reference["amplitudes"][0], abs=1e-5)
    assert got["cycle_amplitude_q2"][0] == pytest.approx(paper_reference["amplitudes"][1], abs=1e-5)
    assert got["floquet_max"][0] == pytest.approx(paper_reference["floquet_max"], abs=1e-5)


def test_unknown_engine_is_refused(ziegler):
    with pytest.raises(ValueError, match="engine"):
        find_cycles(ziegler, ziegler.batch(1), ziegler.initial_state(1), np.array([10.0]), engine="gpu")
