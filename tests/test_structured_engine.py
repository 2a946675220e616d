"""The numba kernels of the exact chain, which solve M a = F in O(N) with alpha = M0^-1
in closed form (pipeline.models.codegen), agree with the numpy engine, heavy tips
included; a run whose M0 is singular (a user model's zero mass) escapes, no traceback."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("numba")

from pipeline.engines.numba_engine import numba_engine  # noqa: E402
from pipeline.engines.registry import get_engine  # noqa: E402
from pipeline.engines.request import ObservationRequest  # noqa: E402
from pipeline.engines.schedule import Schedule  # noqa: E402
from pipeline.models import get_model  # noqa: E402

REQUEST = ObservationRequest(16, 0.2, 0.3, 2.0)


def assert_same(fast: dict, slow: dict) -> None:
    """As tests/test_engine_numba.py's assert_same: counts equal, NaNs where the
    numpy engine has them, the rest to 1e-9 relative."""
    assert list(fast) == list(slow)
    for name, want in slow.items():
        got = fast[name]
        if name in ("crossings", "turns"):
            np.testing.assert_array_equal(got, want, err_msg=name)
            continue
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=f"{name}: NaN positions")
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-300, err_msg=name)


def _runs(model, n: int, rng, tip_mass, tip_inertia):
    """A short sweep (24 runs) with every parameter off its default, each run's step
    inside RK4's stability region (|lambda| dt <= 1 for the fastest mode of the
    linearisation: heavy tips make the chain stiff)."""
    params = model.batch(n=n, lam=rng.uniform(0.01, 0.2, n), mu=rng.uniform(0.05, 0.5, n), kappa=0.7, beta=1.5,
                         gamma=0.1, eta=0.05, tip_mass=tip_mass, tip_inertia=tip_inertia)  # fmt: skip
    y0 = model.initial_state(n, q1_0=rng.uniform(-0.3, 0.3, n), v3_0=rng.uniform(-0.2, 0.2, n))
    fastest = np.abs(np.linalg.eigvals(model.jacobian(params))).max(axis=1)
    schedule = Schedule(dt=np.minimum(rng.uniform(0.02, 0.04, n), 1.0 / fastest), n_steps=rng.integers(100, 300, n))
    return params, y0, schedule


@pytest.mark.slow  # one numba compilation per chain (about 10-30 s the first time)
@pytest.mark.parametrize("n_links", [5, 8])
def test_structured_chain_kernel_agrees_with_the_numpy_engine(n_links):
    """Light to moderate tips (tip_mass <= 10, tip_inertia <= 1): to 1e-9 relative."""
    model = get_model("chain", "exact", n_links)
    assert "ldl_solve(" not in model.numba_source()[0]  # the structured solve
    rng = np.random.default_rng(16 + n_links)
    n = 24
    params, y0, schedule = _runs(model, n, rng, rng.uniform(0, 10, n), rng.uniform(0, 1, n))
    fast = numba_engine(model, params, y0, schedule, REQUEST)
    assert_same(fast, get_engine("numpy")(model, params, y0, schedule, REQUEST))


@pytest.mark.slow  # the same compilations (cached by then)
@pytest.mark.parametrize("n_links", [5, 8])
def test_heavy_tips_run_and_agree_to_their_conditioning(n_links):
    """tip_mass in {1e3, 1e6} x tip_inertia in {0, 1e3, 1e6} (the ranges' top): no
    traceback, no NaN, the same escapes and counts, and the states to the project's
    1e-9 relative: both engines take the same O(N) solve with the same closed-form
    alpha, so their difference is rounding in the same operations (a reviewer
    measured 4e-11 at N = 5), not the conditioning of M0 (up to 1e9 here), which
    bounds each one's distance from the exact solution instead."""
    model = get_model("chain", "exact", n_links)
    rng = np.random.default_rng(26 + n_links)
    n = 24
    tips = np.array([(m, j) for m in (1e3, 1e6) for j in (0.0, 1e3, 1e6)] * 4)
    params, y0, schedule = _runs(model, n, rng, tips[:, 0], tips[:, 1])
    fast = numba_engine(model, params, y0, schedule, REQUEST)
    slow = get_engine("numpy")(model, params, y0, schedule, REQUEST)
    assert np.isfinite(fast["y"]).all() and np.isfinite(slow["y"]).all()
    np.testing.assert_array_equal(np.isfinite(fast["escape_time"]), np.isfinite(slow["escape_time"]))
    for name in ("crossings", "turns"):
        np.testing.assert_array_equal(fast[name], slow[name], err_msg=name)
    scale = np.abs(slow["y"]).max(axis=0)
    assert np.all(np.abs(fast["y"] - slow["y"]).max(axis=0) <= 1e-9 * scale)


@pytest.mark.slow  # one numba compilation per chain (about 30-40 s the first time)
@pytest.mark.parametrize("n_links", [7, 10])
def test_quadratic_chain_kernel_agrees_with_the_numpy_engine(n_links):
    """The cubic chain's O(N) solve (runtime.solve_quadratic, printed inline), light to
    moderate tips, large enough motions that some runs pass the singular set of the
    truncated M (an escape in both engines): to 1e-9 relative, the same escapes."""
    model = get_model("chain", "cubic", n_links)
    assert "ldl_solve(" not in model.numba_source()[0]
    rng = np.random.default_rng(36 + n_links)
    n = 24
    params, y0, schedule = _runs(model, n, rng, rng.uniform(0, 10, n), rng.uniform(0, 1, n))
    amplitude = np.where(np.arange(n) % 2 == 1, 0.9, 0.05)  # every other run starts near or past the singular set
    y0[:n_links] = rng.uniform(-1, 1, (n_links, n)) * amplitude
    fast = numba_engine(model, params, y0, schedule, REQUEST)
    slow = get_engine("numpy")(model, params, y0, schedule, REQUEST)
    assert_same(fast, slow)
    escaped = np.isfinite(slow["escape_time"])
    assert 0 < escaped.sum() < n  # both kinds of run were compared


@pytest.mark.slow  # one numba compilation of a user model's kernel each (5 and 7 links)
@pytest.mark.parametrize(
    "helpers, name",
    [
        ("test_structured_solve", "freetipchain"),  # the cosine solve
        ("test_quadratic_solve", "freetipchain7"),
    ],
)  # the quadratic one
def test_a_zero_mass_escapes_in_the_numba_kernel(helpers, name):
    """m = 0 makes M0 singular: that run's constants or floors are NaN, so it escapes in
    the compiled kernel as in the numpy engine; the other runs agree to 1e-9."""
    import importlib

    module = importlib.import_module(helpers)
    model = module._user_model(name, module._free_tip_chain)
    assert "ldl_solve(" not in model.numba_source()[0]
    params = model.batch(n=3, lam=0.5, m=[1.0, 0.0, 0.5])
    y0 = model.initial_state(3)
    schedule = Schedule(dt=np.full(3, 0.05), n_steps=np.full(3, 40))
    fast = numba_engine(model, params, y0, schedule, REQUEST)
    assert_same(fast, get_engine("numpy")(model, params, y0, schedule, REQUEST))
    assert np.isfinite(fast["escape_time"][1]) and not np.isfinite(fast["escape_time"][[0, 2]]).any()
