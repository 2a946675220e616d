"""The generated numba engine against a small independent reference written here:
plain RK4 from ``model.derivative`` with the same per-run schedule, escape freezing,
envelope windows, tail maxima, zero crossings and decay stop, for the two-bar column
(cubic and exact) and the chain with N = 1, 2, 3, 7. Runs are short and not chaotic,
so the engines agree to 1e-9 relative (the kernel may fuse multiply-adds).

Every model here costs one numba compilation the first time (seconds to tens of
seconds, then loaded from the cache): the tests share a few models.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("numba")

from pipeline.engines import numba_codegen, windows  # noqa: E402
from pipeline.engines import numba_engine as engine_module  # noqa: E402
from pipeline.engines.dense import hermite_peak  # noqa: E402
from pipeline.engines.numba_engine import kernel_module, kernels_cached, numba_engine, warm_up  # noqa: E402
from pipeline.engines.request import ObservationRequest  # noqa: E402
from pipeline.engines.schedule import Schedule  # noqa: E402
from pipeline.engines.tableau import RK4, ButcherTableau  # noqa: E402
from pipeline.models import get_model  # noqa: E402

REQUEST = ObservationRequest(n_windows=32, tail_fraction=0.2, settle_fraction=0.3, escape_radius=2.5)


def ziegler(variant="cubic"):
    return get_model("ziegler", variant)


def chain(n, variant="cubic"):
    return get_model("chain", variant, n)


# ------------------------------------------------------------------ the reference


def reference(model, params, y0, schedule, request, tableau=RK4):
    """The observations of one batch by plain numpy RK4 from model.derivative, every
    lane stepped in lockstep to the batch's last step (a lane that escaped, finished
    or decayed keeps its frozen state, which the observers go on seeing); maxima
    within each step from the cubic Hermite dense output (tested in test_dense)."""
    dof = model.n_dof
    y = np.array(y0, dtype=np.float64)
    n = y.shape[1]
    schedule = schedule.for_batch(n)
    dt, n_steps = schedule.dt.astype(float), schedule.n_steps.astype(np.int64)
    last = int(n_steps.max())
    w_count = request.n_windows
    escape, decay = np.full(n, np.nan), np.full(n, np.nan)
    stop = n_steps.copy()  # the last step each lane takes
    envelope = np.zeros((w_count, n))
    current = np.abs(y[:dof]).max(axis=0)  # NaN if any is, as np.maximum
    window = np.zeros(n, dtype=np.int64)
    floor = request.decay_ratio * current
    hold = np.broadcast_to(np.asarray(request.decay_windows), (n,))
    quiet = np.zeros(n, dtype=np.int64)
    tail_first = windows.first_step_at(n_steps, 1.0 - request.tail_fraction)
    settle_first = windows.first_step_at(n_steps, request.settle_fraction)
    amplitude = np.zeros((dof, n))
    count, first_time, last_time = np.zeros(n, dtype=np.int64), np.full(n, np.nan), np.full(n, np.nan)
    turns = np.zeros(n, dtype=np.int64)
    lanes = np.arange(n)
    with np.errstate(all="ignore"):
        for k in range(1, last + 1):
            new_window = windows.window_of(k, n_steps, w_count)
            entering = new_window != window
            envelope[window[entering], lanes[entering]] = current[entering]
            if request.decay_ratio > 0:
                quiet = np.where(entering, np.where(current <= floor, quiet + 1, 0), quiet)
                decided = entering & (quiet >= hold) & (k < stop) & np.isnan(escape)
                decay[decided] = dt[decided] * k
                stop = np.where(decided, k, stop)
            current = np.where(entering, 0.0, current)
            window = new_window
            running = np.isnan(escape) & (k <= stop)
            slopes = []
            for row in tableau.a:
                stage = y.copy()
                for a_ij, k_j in zip(row, slopes, strict=False):
                    stage = stage + (a_ij * dt) * k_j
                slopes.append(model.derivative(params, stage))
            y_new = y + dt * sum(b_i * k_i for b_i, k_i in zip(tableau.b, slopes, strict=True))
            peaks = hermite_peak(y[:dof], y_new[:dof], y[dof:], y_new[dof:], dt)  # dense output of the step
            inside = (peaks.max(axis=0) <= request.escape_radius) & np.isfinite(y_new[dof:].sum(axis=0))
            escaping = running & ~inside
            escape[escaping] = dt[escaping] * k
            previous = y[0].copy()
            stepped = running & inside
            turns += stepped & (y[dof:] * y_new[dof:] < 0.0).any(axis=0)
            y = np.where(stepped, y_new, y)
            magnitude = np.where(stepped, peaks, np.abs(y[:dof]))
            current = np.maximum(current, magnitude.max(axis=0))
            amplitude = np.where(k >= tail_first, np.maximum(amplitude, magnitude), amplitude)
            crossed = (k >= settle_first) & (previous < 0.0) & (y[0] >= 0.0)
            when = np.minimum(dt * k, dt * n_steps) - dt * (1.0 - previous / (previous - y[0]))
            first_time = np.where(crossed & (count == 0), when, first_time)
            last_time = np.where(crossed, when, last_time)
            count = count + crossed
    envelope[window, lanes] = current
    with np.errstate(invalid="ignore", divide="ignore"):
        period = np.where(count >= 2, (last_time - first_time) / np.maximum(count - 1, 1), np.nan)
    out = {"y": y, "escape_time": escape, "decay_time": decay, "envelope": envelope}
    for i, name in enumerate(model.coordinate_names):
        out[f"amplitude_{name}"] = amplitude[i]
    out["period"] = period
    out["crossings"] = count
    out["turns"] = turns
    return out


def assert_same(ours: dict, expected: dict, rtol: float = 1e-9) -> None:
    assert list(ours) == list(expected)
    for name, want in expected.items():
        got = ours[name]
        assert got.shape == want.shape, name
        if name in ("crossings", "turns"):
            assert got.dtype == np.int64
            np.testing.assert_array_equal(got, want, err_msg=name)
            continue
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=f"{name}: NaN positions")
        np.testing.assert_allclose(got, want, rtol=rtol, atol=1e-300, err_msg=name)


def batch(model, n, rng, lam_scale=1.0, amplitude=0.05, **values):
    """A batch of n runs of ``model``: random loads below/near flutter, random damping
    and a random initial state."""
    params = model.batch(lam=lam_scale * rng.uniform(0.1, 1.0, n), mu=rng.uniform(0.05, 0.5, n), **values)
    y0 = model.initial_state(n)
    y0[: model.n_dof] = rng.uniform(-amplitude, amplitude, (model.n_dof, n))
    y0[model.n_dof :] = rng.uniform(-amplitude, amplitude, (model.n_dof, n))
    return params, y0


# ------------------------------------------------------------ agreement with it


@pytest.mark.parametrize(
    ("model", "lam_scale"),
    [(ziegler("cubic"), 3.0), pytest.param(ziegler("exact"), 3.0, marks=pytest.mark.slow),
     pytest.param(chain(1), 3.0, marks=pytest.mark.slow),  # its own kernel: 4 s cold
     pytest.param(chain(2, "exact"), 3.0, marks=pytest.mark.slow),
     pytest.param(chain(3, "exact"), 1.0, marks=pytest.mark.slow),
     pytest.param(chain(7), 0.15, marks=pytest.mark.slow)],
    ids=lambda v: getattr(v, "key", str(v)),
)  # fmt: skip
def test_engine_matches_the_reference_with_per_run_steps(model, lam_scale):
    """Per-run dt and n_steps (sorted by the engine, not by us), a batch off the block
    size; every observation equals the reference's."""
    rng = np.random.default_rng(model.n_dof)
    n = 9
    params, y0 = batch(model, n, rng, lam_scale=lam_scale)
    schedule = Schedule(dt=rng.uniform(0.05, 0.08, n), n_steps=rng.integers(600, 1200, n))
    ours = numba_engine(model, params, y0, schedule, REQUEST)
    assert_same(ours, reference(model, params, y0, schedule, REQUEST))
    assert ours["y"].shape == (2 * model.n_dof, n) and ours["envelope"].shape == (REQUEST.n_windows, n)
    assert np.isfinite(ours["period"]).any()  # the runs oscillate and are timed


def test_escape_freezes_at_the_last_state_inside():
    """Runs pushed far beyond flutter leave a small radius at different steps: each is
    frozen at its last state inside, its escape time the end of the step that left,
    and the observers go on seeing the frozen state; the others run on."""
    model = ziegler("cubic")
    n = 12
    params = model.batch(lam=np.r_[np.full(8, 12.0), np.full(4, 1.0)], mu=0.1)
    y0 = model.initial_state(n, q1_0=np.linspace(0.01, 0.2, n), q2_0=0.01)
    y0[1, 3] = np.nan  # a non-finite start escapes at the first step
    schedule = Schedule(dt=np.full(n, 0.05), n_steps=np.full(n, 300))
    request = ObservationRequest(n_windows=16, tail_fraction=1.0, settle_fraction=0.0, escape_radius=0.6)
    ours = numba_engine(model, params, y0, schedule, request)
    assert_same(ours, reference(model, params, y0, schedule, request))
    escaped = np.isfinite(ours["escape_time"])
    assert escaped[:8].all() and not escaped[8:].any()
    assert ours["escape_time"][3] == 0.05
    assert len(set(ours["escape_time"][escaped])) >= 4
    assert np.all(np.abs(ours["y"][:2, escaped & ~np.isnan(y0).any(axis=0)]) <= 0.6)


def test_runs_that_stop_before_or_inside_their_tail_match_the_reference():
    """The common update adds only the new state to the maxima: a window starts with
    the state it starts from, the tail maxima start at the tail's first step (set
    then, or from the frozen state afterwards). Runs that escape before their tail,
    inside it, or never; runs that decay before their tail (their maxima before it
    exceed their frozen state); a start at rest at the origin (never a turn or a
    crossing); lengths that differ (their tails and windows start at different steps)."""
    model = ziegler("cubic")
    n = 16
    lam = np.r_[np.full(6, 12.0), np.full(10, 1.0)]
    mu = np.r_[np.full(14, 0.1), 3.0, 3.0]  # the last two decay fast
    params = model.batch(lam=lam, mu=mu)
    y0 = model.initial_state(n, q1_0=np.linspace(0.01, 0.3, n), q2_0=-0.02)
    y0[:, -3] = 0.0  # at rest at the origin: stays there
    steps = np.r_[np.arange(60, 360, 50), np.arange(100, 900, 100), 3000, 3000]
    schedule = Schedule(dt=np.full(n, 0.05), n_steps=steps)
    request = ObservationRequest(24, 0.1, 0.2, 0.8, decay_ratio=0.05, decay_windows=1)
    ours = numba_engine(model, params, y0, schedule, request)
    assert_same(ours, reference(model, params, y0, schedule, request))
    tail_start = windows.first_step_at(steps, 0.9) * 0.05
    escaped = np.isfinite(ours["escape_time"])
    assert (escaped & (ours["escape_time"] < tail_start)).any() and (~escaped).sum() >= 6
    decayed = np.isfinite(ours["decay_time"])
    assert decayed[-2:].all() and (ours["decay_time"][-2:] < tail_start[-2:]).all()
    assert ours["amplitude_q1"][-3] == 0.0 and ours["turns"][-3] == 0 and ours["crossings"][-3] == 0


def test_a_block_of_starts_outside_the_radius_escapes_at_the_first_step():
    """Every start outside the radius (or NaN): each escapes at step 1 unmoved (set
    when the block is loaded; no step is taken), and the observers see its start."""
    model = ziegler("cubic")
    y0 = model.initial_state(3, q1_0=np.array([0.9, -0.2, 0.1]), q2_0=np.array([0.0, 1.5, np.nan]))
    schedule = Schedule(dt=np.full(3, 0.05), n_steps=np.array([40, 60, 80]))
    request = ObservationRequest(8, 1.0, 0.0, 0.6)
    ours = numba_engine(model, model.batch(n=3), y0, schedule, request)
    assert_same(ours, reference(model, model.batch(n=3), y0, schedule, request))
    np.testing.assert_array_equal(ours["escape_time"], np.full(3, 0.05))


def test_a_run_alone_equals_the_same_run_in_a_batch():
    """Batch independence: each run of a batch (other lengths, escapes, its block
    position, compaction) gives every observation bit for bit as when run alone."""
    model = ziegler("cubic")
    n = engine_module.BLOCK + 7
    rng = np.random.default_rng(8)
    params, y0 = batch(model, n, rng, lam_scale=6.0, amplitude=0.3)
    schedule = Schedule(dt=rng.uniform(0.02, 0.05, n), n_steps=rng.integers(50, 400, n))
    together = numba_engine(model, params, y0, schedule, REQUEST)
    assert np.isfinite(together["escape_time"]).any() and np.isnan(together["escape_time"]).any()
    for i in (0, 3, n // 2, n - 1):
        alone = numba_engine(model, params.take([i]), y0[:, [i]], schedule.take([i]), REQUEST)
        for name, values in alone.items():
            np.testing.assert_array_equal(values, together[name][..., [i]], err_msg=f"{name} of run {i}")


@pytest.mark.slow
def test_decayed_runs_stop_where_the_reference_stops_them():
    model = ziegler("exact")
    n = 40
    rng = np.random.default_rng(11)
    params = model.batch(lam=rng.uniform(0.2, 3.0, n), mu=rng.uniform(0.0, 3.0, n))
    y0 = model.initial_state(n, q1_0=rng.uniform(-0.2, 0.2, n), q2_0=rng.uniform(-0.2, 0.2, n))
    schedule = Schedule(dt=rng.uniform(0.04, 0.08, n), n_steps=rng.integers(800, 1500, n))
    request = ObservationRequest(32, 0.1, 0.5, 2.5, decay_ratio=1e-3, decay_windows=rng.integers(1, 4, n))
    ours = numba_engine(model, params, y0, schedule, request)
    assert_same(ours, reference(model, params, y0, schedule, request))
    decayed = np.isfinite(ours["decay_time"])
    assert 5 <= decayed.sum() <= n - 5
    assert np.unique(ours["decay_time"][decayed]).size > 3


@pytest.mark.slow
def test_chain_of_two_links_is_the_two_bar_column():
    rng = np.random.default_rng(2)
    for variant in ("cubic", "exact"):
        params, y0 = batch(ziegler(variant), 20, rng, lam_scale=3.0)
        values = {name: getattr(params, name) for name in ziegler(variant).parameter_names}
        schedule = Schedule(dt=np.full(20, 0.03), n_steps=rng.integers(200, 500, 20))
        two_bar = numba_engine(ziegler(variant), params, y0, schedule, REQUEST)
        two_links = numba_engine(chain(2, variant), chain(2, variant).batch(**values), y0, schedule, REQUEST)
        assert_same(two_links, two_bar, rtol=1e-11)


def test_blocks_sliced_across_calls_and_batch_order_do_not_matter(monkeypatch):
    """More lanes than a block, the wrapper calling the kernel one block at a time
    (interrupt slices), and a reversed batch: the same results, bit for bit."""
    model = ziegler("cubic")
    n = 2 * engine_module.BLOCK + 5
    rng = np.random.default_rng(3)
    params, y0 = batch(model, n, rng, lam_scale=3.0)
    schedule = Schedule(dt=rng.uniform(0.02, 0.05, n), n_steps=rng.integers(50, 150, n))
    whole = numba_engine(model, params, y0, schedule, REQUEST)
    monkeypatch.setattr(engine_module, "SLICE_SECONDS", 0.0)  # one block per call
    calls = []
    module = kernel_module(model)
    kernel = module._integrate
    monkeypatch.setattr(module, "_integrate", lambda *a: (calls.append(a[12:14]), kernel(*a)))
    reverse = np.arange(n)[::-1]
    flipped = numba_engine(model, params.take(reverse), y0[:, reverse], schedule.take(reverse), REQUEST)
    assert calls == [(0, 1), (1, 2), (2, 3)]
    for name, values in whole.items():
        np.testing.assert_array_equal(flipped[name][..., reverse], values, err_msg=name)


@pytest.mark.slow
def test_the_single_rate_site_kernel_equals_the_per_stage_one(monkeypatch):
    """Large N compiles the stages as one loop with one rate call; forced on for the
    two-bar column it gives the default kernel's results (and is another kernel)."""
    model = ziegler("exact")
    rng = np.random.default_rng(4)
    params, y0 = batch(model, 20, rng, lam_scale=3.0)
    schedule = Schedule(dt=rng.uniform(0.02, 0.05, 20), n_steps=rng.integers(100, 300, 20))
    per_stage = numba_engine(model, params, y0, schedule, REQUEST)
    default = kernel_module(model)
    monkeypatch.setattr(numba_codegen, "SINGLE_SITE_MIN", 1)
    assert kernel_module(model) is not default and "for stage in range(STAGES)" in numba_codegen.kernel_source(model)
    assert_same(numba_engine(model, params, y0, schedule, REQUEST), per_stage, rtol=1e-12)


@pytest.mark.slow
def test_the_fused_stage_loop_equals_the_per_stage_loops(monkeypatch):
    """Up to FUSED_STAGES_MAX the stages of a lane run in one lane loop (rate compiled
    once); the per-stage loops give the same observations bit for bit, escapes
    included. Chains keep the per-stage loops (there the fused loop is not SIMD)."""
    model = ziegler("cubic")
    assert "for stage in range(STAGES)" not in numba_codegen.kernel_source(model)  # off by default
    rng = np.random.default_rng(8)
    n = 150
    params, y0 = batch(model, n, rng, lam_scale=6.0, amplitude=0.3)
    schedule = Schedule(dt=rng.uniform(0.02, 0.05, n), n_steps=rng.integers(100, 2000, n))
    per_stage = numba_engine(model, params, y0, schedule, REQUEST)
    assert np.isfinite(per_stage["escape_time"]).any() and np.isnan(per_stage["escape_time"]).any()
    default = kernel_module(model)
    monkeypatch.setattr(numba_codegen, "FUSED_STAGES_MAX", numba_codegen.FUSED_STAGES_TRIAL)
    assert kernel_module(model) is not default
    assert "for stage in range(STAGES)" in numba_codegen.kernel_source(model)
    assert "for stage in range(STAGES)" not in numba_codegen.kernel_source(chain(3))
    assert_same(numba_engine(model, params, y0, schedule, REQUEST), per_stage, rtol=0.0)


@pytest.mark.slow
def test_the_deferred_rare_update_equals_the_full_update(monkeypatch):
    """The SIMD loop takes the common case and ``_rare_update`` the lane-steps with a
    velocity reversal or an upward zero crossing (DEFER_RARE); a kernel with every
    lane on the full update gives the same observations, escapes included."""
    model = ziegler("cubic")
    rng = np.random.default_rng(5)
    n = 150  # two full blocks and a partial one
    params, y0 = batch(model, n, rng, lam_scale=6.0, amplitude=0.3)
    schedule = Schedule(dt=rng.uniform(0.02, 0.05, n), n_steps=rng.integers(100, 2000, n))
    deferred = numba_engine(model, params, y0, schedule, REQUEST)
    assert np.isfinite(deferred["escape_time"]).any() and np.isnan(deferred["escape_time"]).any()
    default = kernel_module(model)
    monkeypatch.setattr(numba_codegen, "DEFER_RARE", False)
    assert kernel_module(model) is not default and "_rare_update" not in numba_codegen.kernel_source(model)
    # To rounding (1e-9, assert_same's default): the rare update is compiled apart,
    # its multiply-adds fused differently from the SIMD loop's.
    assert_same(numba_engine(model, params, y0, schedule, REQUEST), deferred)
    assert_same(deferred, reference(model, params, y0, schedule, REQUEST))


@pytest.mark.slow
def test_tail_maxima_apart_equal_those_in_the_update_loop(monkeypatch):
    """The tail maxima in a loop of their own from the block's first tail step on
    (TAIL_APART) give the observations of the kernel taking them in the update loop
    at every step, bit for bit (the same values: before its tail a lane's maxima are
    overwritten at the tail's first step), escapes, decays and per-run steps included."""
    model = ziegler("cubic")
    rng = np.random.default_rng(11)
    n = 150
    params, y0 = batch(model, n, rng, lam_scale=6.0, amplitude=0.3)
    schedule = Schedule(dt=rng.uniform(0.02, 0.05, n), n_steps=rng.integers(100, 2000, n))
    request = ObservationRequest(32, 0.2, 0.3, 2.5, decay_ratio=0.5, decay_windows=3)
    apart = numba_engine(model, params, y0, schedule, request)
    assert np.isfinite(apart["escape_time"]).any() and np.isfinite(apart["decay_time"]).any()
    default = kernel_module(model)
    monkeypatch.setattr(numba_codegen, "TAIL_APART", False)
    assert kernel_module(model) is not default and "tail_from:" not in numba_codegen.kernel_source(model)
    assert_same(numba_engine(model, params, y0, schedule, request), apart, rtol=0.0)


@pytest.mark.slow
def test_rare_lanes_marked_as_bits_equal_those_marked_in_a_row(monkeypatch):
    """The rare lanes marked as the bits of one integer per step and visited by their
    trailing-zero counts (RARE_BITS) give the observations of the kernel marking them
    in its RARE row and scanning every lane, bit for bit: full blocks of 64 lanes (so
    lane 63, the sign bit, is marked too), a partial block, escapes, decays, per-run
    steps and compaction."""
    model = ziegler("cubic")
    rng = np.random.default_rng(17)
    n = 2 * 64 + 22
    params, y0 = batch(model, n, rng, lam_scale=6.0, amplitude=0.3)
    schedule = Schedule(dt=rng.uniform(0.02, 0.05, n), n_steps=rng.integers(100, 2000, n))
    request = ObservationRequest(32, 0.2, 0.3, 2.5, decay_ratio=0.5, decay_windows=3)
    assert numba_codegen.rare_bits(2) and "_trailing_zeros(marks)" in numba_codegen.kernel_source(model)
    bits = numba_engine(model, params, y0, schedule, request)
    assert np.isfinite(bits["escape_time"]).any() and np.isfinite(bits["decay_time"]).any()
    last_lanes = np.argsort(schedule.n_steps, kind="stable")[[63, 127]]  # lane 63 of each full block
    assert (bits["turns"][last_lanes] + bits["crossings"][last_lanes] > 0).all()
    default = kernel_module(model)
    monkeypatch.setattr(numba_codegen, "RARE_BITS", False)
    assert kernel_module(model) is not default and "_trailing_zeros" not in numba_codegen.kernel_source(model)
    assert_same(numba_engine(model, params, y0, schedule, request), bits, rtol=0.0)


@pytest.mark.slow
@pytest.mark.parametrize("model", [ziegler("cubic"), chain(1)], ids=["two-bar", "chain-1"])
def test_the_calm_chain_marks_the_lanes_the_special_test_marks(monkeypatch, model):
    """The common update's tests as one compare per |q_i| and the velocities' sum,
    negated into ``calm`` (CALM_CHAIN), give the observations of the kernel testing
    ``peak <= radius`` and the whole state's sum into ``special``, bit for bit:
    escapes (the radius and non-finite states), decays, turns, crossings, per-run
    steps, full and partial blocks."""
    rng = np.random.default_rng(23)
    n = 2 * 64 + 22
    params, y0 = batch(model, n, rng, lam_scale=6.0, amplitude=0.3)
    y0[model.n_dof, 5] = np.inf  # a non-finite velocity at the start: escapes at step 1
    schedule = Schedule(dt=rng.uniform(0.02, 0.05, n), n_steps=rng.integers(100, 2000, n))
    request = ObservationRequest(32, 0.2, 0.3, 2.5, decay_ratio=0.5, decay_windows=3)
    source = numba_codegen.kernel_source(model)
    assert numba_codegen.CALM_CHAIN and "calm = inside & " in source and "special" not in source
    calm = numba_engine(model, params, y0, schedule, request)
    assert np.isfinite(calm["escape_time"]).any() and np.isfinite(calm["decay_time"]).any()
    assert calm["turns"].sum() > 0 and calm["crossings"].sum() > 0
    default = kernel_module(model)
    monkeypatch.setattr(numba_codegen, "CALM_CHAIN", False)
    assert kernel_module(model) is not default and "special = running & " in numba_codegen.kernel_source(model)
    assert_same(numba_engine(model, params, y0, schedule, request), calm, rtol=0.0)


def test_rare_lanes_are_bits_only_in_blocks_that_fit_an_integer(monkeypatch):
    """RARE_BITS prints the bit marks for blocks of up to 64 lanes and the RARE row
    otherwise (a block of 128 lanes would not fit one int64)."""
    model = ziegler("cubic")
    source = numba_codegen.kernel_source(model)
    assert "rare |= (1 << lane)" in source and "_trailing_zeros" in source
    assert "= 1.0 if marked else 0.0" not in source
    monkeypatch.setattr(numba_codegen, "block_size", lambda n_dof: 128)
    assert not numba_codegen.rare_bits(2)
    wide = numba_codegen.kernel_source(model)
    assert "_trailing_zeros" not in wide and "= 1.0 if marked else 0.0" in wide and "rare += 1" in wide
    compile(wide, "<128-lane kernel>", "exec")


# ------------------------------------------------------------ generated source


def test_the_stage_code_comes_from_the_tableau():
    """Zero a_ij are skipped, equal weights b grouped (RK4: two multiplies by dt/6 and
    dt/3), and another tableau (the 3/8 rule) prints a different, valid kernel."""
    source = numba_codegen.kernel_source(chain(3))
    assert "0.0 * h" not in source
    # a10, a21, a32; then b = 1/6 and 1/3, in the common update and in _rare_update
    updates = 2 if numba_codegen.DEFER_RARE else 1
    assert source.count("* h\n") == 3 + 2 * updates
    assert f"g0 = {1 / 6!r} * h" in source and f"g1 = {1 / 3!r} * h" in source
    assert "def ldl_solve" in source and "N_DOF = 3" in source
    three_eighths = ButcherTableau(
        "3/8", 4, ((), (1 / 3,), (-1 / 3, 1.0), (1.0, -1.0, 1.0)), (1 / 8, 3 / 8, 3 / 8, 1 / 8), (0, 1 / 3, 2 / 3, 1)
    )
    other = numba_codegen.kernel_source(ziegler(), three_eighths)
    compile(other, "<3/8 kernel>", "exec")
    assert other.count("* h\n") == 6 + 2 * updates and "def ldl_solve" not in other


def test_ldl_solve_solves_symmetric_systems():
    import numba

    for n in (3, 5, numba_codegen.LDL_UNROLL_MAX + 2):
        namespace = {"numba": numba, "math": math, "np": np}
        source = numba_codegen.ldl_source(n) + "\n@numba.njit\ndef run(s, n, floor):\n    ldl_solve(s, n, floor)\n"
        exec(source, namespace)
        no_floor = (0.0,) * n
        rng = np.random.default_rng(n)
        a = rng.normal(size=(n, n))
        m = a @ a.T + n * np.eye(n)
        f = rng.normal(size=n)
        scratch = np.zeros((n, n + 1))
        scratch[:, :n] = np.triu(m)
        scratch[:, n] = f
        namespace["run"](scratch, n, no_floor)
        np.testing.assert_allclose(scratch[:, n], np.linalg.solve(m, f), rtol=1e-12)
        # An indefinite M (outside a model's validity) gives NaN, never a number.
        indefinite = m - (np.linalg.eigvalsh(m)[0] + 1.0) * np.eye(n)
        scratch[:, :n] = np.triu(indefinite)
        scratch[:, n] = f
        namespace["run"](scratch, n, no_floor)
        assert np.isnan(scratch[:, n]).any()
        # A positive pivot at or below both its floor (the model's per-run floors) and
        # 1e-6 of its diagonal entry too: M = L D L^T with a last pivot of 1e-9.
        lower = np.tril(rng.normal(size=(n, n)), -1) * (0.3 / n) + np.eye(n)  # mild: the pivot computes to 1e-12
        last_pivot = 1e-9
        near = lower @ np.diag([1.0] * (n - 1) + [last_pivot]) @ lower.T
        assert last_pivot < numba_codegen.MASS_PIVOT_FLOOR * near[-1, -1]
        for floor, solved in ((0.999 * last_pivot, True), (1.001 * last_pivot, False)):
            scratch[:, :n] = np.triu(near)
            scratch[:, n] = f
            namespace["run"](scratch, n, (0.0,) * (n - 1) + (floor,))
            assert np.isfinite(scratch[:, n]).all() == solved, (n, floor)


# ------------------------------------------------------------ cache and API


def test_warm_up_then_kernels_cached_and_a_new_process_loads_them():
    models = (ziegler("cubic"), chain(1))
    warm_up(models)
    assert kernels_cached(models)
    assert kernel_module(models[0]) is kernel_module(models[0])
    assert not kernels_cached(("cubic",))  # not a Model: unsure, so False
    script = (
        "import numpy as np\n"
        "from pipeline.models import get_model\n"
        "from pipeline.engines.numba_engine import kernel_module, kernels_cached, warm_up\n"
        "m = get_model('ziegler', 'cubic')\n"
        "assert kernels_cached([m])\n"
        "warm_up([m])\n"
        "stats = kernel_module(m)._integrate.stats\n"
        "print(sum(stats.cache_hits.values()), sum(stats.cache_misses.values()))\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    hits, misses = done.stdout.split()[-2:]
    assert int(misses) == 0 and int(hits) >= 1


def test_recording_and_wrong_shapes_are_refused():
    model = ziegler()
    params = model.batch(n=1)
    schedule = Schedule.from_step(1.0, 0.1)
    with pytest.raises(ValueError, match="record"):
        numba_engine(model, params, model.initial_state(1), schedule, REQUEST, recorder=object())
    with pytest.raises(ValueError, match="shape"):
        numba_engine(chain(3), params, model.initial_state(1), schedule, REQUEST)


def test_engine_lookup_finds_it():
    from pipeline.engines.registry import get_engine

    assert get_engine("numba") is numba_engine


@pytest.mark.parametrize(
    "model",
    [ziegler("cubic"), pytest.param(ziegler("exact"), marks=pytest.mark.slow),  # lane_trig inlined: 9 s cold
     pytest.param(chain(3, "exact"), marks=pytest.mark.slow)],
    ids=lambda m: getattr(m, "key", str(m)),
)  # fmt: skip
def test_agrees_with_the_numpy_engine(model):
    from pipeline.engines.registry import get_engine

    rng = np.random.default_rng(7)
    n = 30
    params, y0 = batch(model, n, rng, lam_scale=3.0 if model.n_dof == 2 else 1.0)
    schedule = Schedule(dt=rng.uniform(0.02, 0.05, n), n_steps=rng.integers(100, 400, n))
    request = ObservationRequest(32, 0.2, 0.3, 1.0, decay_ratio=1e-2, decay_windows=2)
    assert_same(
        numba_engine(model, params, y0, schedule, request), get_engine("numpy")(model, params, y0, schedule, request)
    )


def test_compiled_code_allocates_cache_line_aligned_arrays():
    """Arrays a kernel allocates (its block work array) start on a cache line
    (numba_codegen.ARRAY_ALIGNMENT), whatever their size: at numba's own 32 bytes an
    AVX-512 work array may straddle lines, and a process's speed depended on it."""
    import numba

    from pipeline.engines import numba_codegen, numba_engine  # noqa: F401  (sets the alignment)

    @numba.njit
    def allocate(n):
        return np.empty(n), np.empty((n, 3))

    for n in (1, 3, 7, 57 * 64, 12345):
        for array in allocate(n):
            assert array.ctypes.data % numba_codegen.ARRAY_ALIGNMENT == 0


def test_one_compiled_signature_serves_every_batch():
    """warm_up's tiny batch and a sweep's batches (one run, per-run decay windows as
    a read-only broadcast view) reach the same compiled kernel: numba types read-only
    arrays apart, and a second signature compiled inside the sweep after warm_up."""
    from pipeline.engines.numba_engine import kernel_module, numba_engine, warm_up

    model = get_model("ziegler", "cubic")
    warm_up((model,))
    request = ObservationRequest(4, 0.1, 0.5, 2.5, decay_windows=np.full(1, 3))
    numba_engine(model, model.batch(n=1), model.initial_state(1), Schedule(np.full(1, 0.01), np.full(1, 20)), request)
    assert len(kernel_module(model)._integrate.signatures) == 1
