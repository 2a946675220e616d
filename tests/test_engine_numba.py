"""The numba engine against the numpy reference engine: the same observations (to
rounding) for both models, stable, limit-cycle, escaping and undamped runs with
per-trajectory steps, block remainders, the observers' corner cases, and the same
labels through ``run_batch``."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("numba")

from pipeline.classification.classify import Thresholds  # noqa: E402
from pipeline.study.config import SolverConfig  # noqa: E402
from pipeline.engines.numba_engine import BLOCK, _next_boundary, _window, kernels_cached, numba_engine, warm_up  # noqa: E402
from pipeline.engines.registry import ObservationRequest, get_engine, numpy_engine  # noqa: E402
from pipeline.engines.numpy_engine import Schedule  # noqa: E402
from pipeline.models.legacy import Parameters, initial_state  # noqa: E402
from pipeline.engines.observers import Recorder  # noqa: E402
from pipeline.study.simulate import FEATURE_COLUMNS, run_batch  # noqa: E402

MODELS = ("cubic", "exact")
REQUEST = ObservationRequest(n_windows=256, tail_fraction=0.1, settle_fraction=0.5, escape_radius=2.5)
#: stable (the paper's case), limit cycle (the paper's), escaping, undamped
CASES = {"lam": [1.0, 4.0, 15.0, 1.0], "mu": [0.1, 2.0, 0.1, 0.0]}


def assert_same_observations(ours: dict, reference: dict, rtol: float = 1e-9) -> None:
    assert ours.keys() == reference.keys()
    for name, expected in reference.items():
        got = ours[name]
        assert got.shape == expected.shape and got.dtype == expected.dtype, name
        if name == "crossings":
            np.testing.assert_array_equal(got, expected, err_msg=name)
            continue
        np.testing.assert_array_equal(np.isnan(got), np.isnan(expected), err_msg=f"{name}: NaN positions")
        tolerance = 1e-12 if name == "escape_time" else rtol
        np.testing.assert_allclose(got, expected, rtol=tolerance, atol=0.0, err_msg=name)


def both_engines(model: str, params: Parameters, y0: np.ndarray, schedule: Schedule, request=REQUEST):
    return (
        numba_engine(model, params, y0, schedule, request),
        numpy_engine(model, params, y0, schedule, request),
    )


def test_warm_up_compiles_both_models():
    warm_up()
    assert kernels_cached(("cubic", "exact"))  # on disk for this version of the source
    assert not kernels_cached(("no such model",))


@pytest.mark.parametrize("model", MODELS)
def test_paper_cases_with_per_trajectory_steps_agree_with_numpy(model):
    params = Parameters.batch(**CASES)
    schedule = Schedule.from_step(120.0, np.array([0.02, 0.03, 0.015, 0.025]))
    assert len(set(schedule.n_steps)) == 4
    ours, reference = both_engines(model, params, initial_state(4, 0.01, 0.01), schedule)
    assert_same_observations(ours, reference)
    # the cases are what they claim: only lam = 15 escapes; the limit cycle oscillates
    assert list(np.isfinite(ours["escape_time"])) == [False, False, True, False]
    assert np.isfinite(ours["period"][[0, 1, 3]]).all() and ours["crossings"][1] >= 2


@pytest.mark.parametrize("n", [1, 7, 1000])
def test_batch_sizes_off_the_block_size(n):
    assert n % BLOCK != 0
    rng = np.random.default_rng(n)
    params = Parameters.batch(lam=rng.uniform(0.5, 8.0, n), mu=rng.uniform(0.0, 1.0, n))
    schedule = Schedule.from_step(30.0, rng.uniform(0.01, 0.05, n))
    ours, reference = both_engines("cubic", params, initial_state(n, 0.01, 0.01), schedule)
    assert_same_observations(ours, reference)


def test_observers_corner_cases_agree_with_numpy():
    """More windows than steps, escapes in every part of the run (frozen states fill
    the later windows and the tail), a whole run in the tail, a run that never
    settles, gravity, and a non-finite start."""
    n = 12
    rng = np.random.default_rng(5)
    params = Parameters.batch(lam=rng.uniform(0.5, 20.0, n), mu=rng.uniform(0.0, 0.5, n), gamma=0.3)
    y0 = initial_state(n, rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n), 0.2, -0.1)
    y0[1, 3] = np.nan
    schedule = Schedule(dt=rng.uniform(0.05, 0.2, n), n_steps=rng.integers(3, 200, n))
    for model in MODELS:
        for request in (
            ObservationRequest(n_windows=16, tail_fraction=1.0, settle_fraction=0.0, escape_radius=0.5),
            ObservationRequest(n_windows=7, tail_fraction=0.0, settle_fraction=0.9, escape_radius=1.0),
        ):
            ours, reference = both_engines(model, params, y0, schedule, request)
            assert_same_observations(ours, reference)
            assert np.isfinite(ours["escape_time"]).sum() >= 3


def test_window_boundaries_follow_the_window_formula():
    """The kernel finds each lane's next envelope window from _next_boundary instead
    of dividing every step; it must agree with _window (the Envelope formula)."""
    window, boundary = _window.py_func, _next_boundary.py_func
    for n in range(1, 30):
        for n_windows in range(1, 40):
            windows = [window(step, n, n_windows) for step in range(1, n + 3)]
            for w in set(windows) - {n_windows - 1}:
                first_later = 1 + next(k for k, v in enumerate(windows) if v > w)
                assert boundary(w, n, n_windows) == first_later, (n, n_windows, w)
            assert boundary(n_windows - 1, n, n_windows) == np.inf


def test_results_do_not_depend_on_the_batch_they_are_in():
    params = Parameters.batch(lam=np.linspace(0.5, 6.0, 40), mu=0.2)
    schedule = Schedule.from_step(20.0, np.linspace(0.01, 0.05, 40))
    y0 = initial_state(40, 0.01, 0.01)
    whole = numba_engine("cubic", params, y0, schedule, REQUEST)
    reverse = np.arange(40)[::-1]
    flipped = numba_engine("cubic", params.take(reverse), y0[:, reverse], schedule.take(reverse), REQUEST)
    for name, values in whole.items():
        np.testing.assert_array_equal(flipped[name][..., reverse], values, err_msg=name)


def test_recording_is_refused():
    params = Parameters.batch(n=1)
    with pytest.raises(ValueError, match="record"):
        numba_engine("cubic", params, initial_state(1, 0.01, 0.01), Schedule.from_step(1.0, 0.1), REQUEST, Recorder())


def test_engine_lookup_finds_it():
    assert get_engine("numba") is numba_engine


@pytest.mark.parametrize("model", MODELS)
def test_run_batch_labels_agree_with_the_numpy_engine(model):
    params = Parameters.batch(lam=CASES["lam"] + [2.5], mu=CASES["mu"] + [0.05])
    y0 = initial_state(len(params), 0.01, 0.01)
    numba_solver = SolverConfig(model=model, t_end=400.0, t_max=1600.0, engine="numba")
    ours = run_batch(params, y0, numba_solver, Thresholds())
    reference = run_batch(params, y0, SolverConfig(**{**numba_solver.__dict__, "engine": "numpy"}), Thresholds())
    assert list(ours["label"]) == list(reference["label"])
    assert list(ours["label"]) == ["stable", "limit_cycle", "flutter", "neutral", "limit_cycle"]
    for name in FEATURE_COLUMNS:
        # growth rates near zero (limit cycles, ~1e-8 1/s) also get an absolute 1e-15 1/s
        atol = 1e-15 if name == "growth_rate" else 0.0
        np.testing.assert_allclose(ours[name], reference[name], rtol=1e-9, atol=atol, err_msg=name)
    np.testing.assert_array_equal(ours["t_end_used"], reference["t_end_used"])


def test_compaction_when_most_lanes_escape_early():
    """Most lanes of a block escape within seconds and leave the active lanes; the
    few long runs and every observation still equal the numpy engine's."""
    n = 300
    lam = np.where(np.arange(n) % 5 == 0, 1.0, 15.0)  # 1 in 5 stays inside
    params = Parameters.batch(lam=lam, mu=0.1)
    schedule = Schedule.from_step(60.0, 0.02)
    ours, reference = both_engines("cubic", params, initial_state(n, 0.01, 0.01), schedule)
    assert np.isfinite(ours["escape_time"]).sum() == n - n // 5
    assert_same_observations(ours, reference)


def test_decayed_runs_stop_at_the_same_step_in_both_engines():
    """Strongly damped runs fall below decay_ratio x their start and stop, at
    different steps (per-run dt, n_steps and hold windows); weakly damped and
    unstable ones run on. Everything else must still agree."""
    n = 300
    rng = np.random.default_rng(11)
    params = Parameters.batch(lam=rng.uniform(0.2, 6.0, n), mu=rng.uniform(0.0, 2.5, n))
    y0 = initial_state(n, rng.uniform(-0.2, 0.2, n), rng.uniform(-0.2, 0.2, n))
    schedule = Schedule(dt=rng.uniform(0.02, 0.06, n), n_steps=rng.integers(2000, 6000, n))
    request = ObservationRequest(64, 0.1, 0.5, 2.5, decay_ratio=1e-6, decay_windows=rng.integers(1, 6, n))
    for model in MODELS:
        ours, reference = both_engines(model, params, y0, schedule, request)
        assert_same_observations(ours, reference)
        decayed = np.isfinite(reference["decay_time"])
        assert 20 <= decayed.sum() <= n - 20
        assert np.unique(reference["decay_time"][decayed]).size > 10
        assert not np.any(decayed & np.isfinite(reference["escape_time"]))
