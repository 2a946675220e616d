"""Tests of pipeline.engines.numba_flow (the shooting's compiled RK4 flow).

The reference is the numpy flow of the shooting, ``periodic._rk4`` on
``model.accelerations``: the same RK4 steps of the same equations, so the compiled
flow agrees with it to rounding (the kernel fuses multiply-adds: 1e-9 relative is
the models issue's rule; short runs, not chaotic). What ``periodic`` measures from
the recorded path (max / min of every component, the cubic Hermite peaks of the
q_i) is compared too, computed by ``periodic``'s own code from either path. The
RK4 flow itself is checked against DOP853 to its truncation error.

Every model here costs one numba compilation the first time (seconds, the 5-link
chain ~15 s; then loaded from the cache).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

pytest.importorskip("numba")

from pipeline.analysis.periodic import _field, _hermite_peaks, _rk4  # noqa: E402
from pipeline.engines import numba_flow  # noqa: E402
from pipeline.models import get_model  # noqa: E402

RTOL = 1e-9
STEPS, RECORD = 300, 120


def _models():
    return {
        "ziegler-cubic": get_model("ziegler", "cubic"),
        "ziegler-exact": get_model("ziegler", "exact"),
        "chain3": get_model("chain", "cubic", 3),
        "chain5": get_model("chain", "cubic", 5),
    }


def _batch(model, n: int = 5):
    """n runs above flutter with large swings (0.4 rad): far from the linear regime, so
    the nonlinear terms are exercised; each run its own step."""
    lam = np.linspace(3.0, 4.0, n) if model.key.startswith("ziegler") else np.linspace(0.7, 0.9, n)
    params = model.batch(n, lam=lam, mu=np.linspace(0.2, 1.0, n))
    y0 = np.zeros((2 * model.n_dof, n))
    y0[: model.n_dof] = np.linspace(0.1, 0.4, n)[None, :] * np.linspace(1.0, -0.5, model.n_dof)[:, None]
    y0[model.n_dof] = 0.05
    h = np.linspace(0.01, 0.03, n)
    return params, y0, h


def _compiled(model, params, y, h, steps, record=0, record_lanes=None):
    module = numba_flow.flow_module(model)
    return numba_flow.rk4(module, numba_flow.parameter_rows(model, params), y, h, steps, record, record_lanes)


def _close(actual, expected, rtol=RTOL):
    """|actual - expected| <= rtol x the largest |expected| of each component (the
    scale of a state component is its size, not its value at a zero crossing)."""
    others = tuple(axis for axis in range(expected.ndim) if axis != expected.ndim - 2)
    scale = np.abs(expected).max(axis=others, keepdims=True)
    error = np.abs(actual - expected)
    assert (error <= rtol * scale).all(), f"largest relative error {(error / scale).max():.3g}"


@pytest.mark.parametrize(
    "name",
    [
        "ziegler-cubic",
        pytest.param("ziegler-exact", marks=pytest.mark.slow),  # lane_trig inlined: 5 s cold
        pytest.param("chain3", marks=pytest.mark.slow),  # compiles a chain-3 flow: 5 s cold
        pytest.param("chain5", marks=pytest.mark.slow),
    ],
)
def test_flow_matches_the_numpy_flow(name):
    """End state, path, per-component max / min and Hermite peaks of the q_i agree with
    the numpy RK4 of periodic._rk4 to 1e-9 relative."""
    model = _models()[name]
    params, y0, h = _batch(model)
    dof = model.n_dof
    end, path = _compiled(model, params, y0, h, STEPS, RECORD)
    ref_end, ref_path = _rk4(_field(model, params), y0, h, STEPS, RECORD)
    assert path.shape == ref_path.shape == (RECORD + 1, 2 * dof, len(params))
    assert np.abs(ref_end[:dof]).max() > 0.05  # a large motion, not the linear regime
    _close(end[None], ref_end[None])
    _close(path, ref_path)
    for got, want in ((path.max(axis=0), ref_path.max(axis=0)), (path.min(axis=0), ref_path.min(axis=0))):
        _close(got[None], want[None])
    high, low = _hermite_peaks(path[:, :dof], path[:, dof:], h)
    ref_high, ref_low = _hermite_peaks(ref_path[:, :dof], ref_path[:, dof:], h)
    _close(high[None], ref_high[None])
    _close(low[None], ref_low[None])


def test_record_semantics():
    """record = steps keeps the start as path[0]; the path ends at the end state; no
    record: an empty path; record_lanes: the path of the first runs only, the same
    numbers; record > steps is refused."""
    model = _models()["ziegler-cubic"]
    params, y0, h = _batch(model)
    end, path = _compiled(model, params, y0, h, 50, 50)
    assert path.shape == (51, 4, 5)
    np.testing.assert_array_equal(path[0], y0)
    np.testing.assert_array_equal(path[-1], end)
    alone, empty = _compiled(model, params, y0, h, 50)
    np.testing.assert_array_equal(alone, end)
    assert empty.shape == (0, 4, 5)
    _, first_two = _compiled(model, params, y0, h, 50, 10, record_lanes=2)
    assert first_two.shape == (11, 4, 2)
    np.testing.assert_array_equal(first_two, path[-11:, :, :2])
    with pytest.raises(ValueError, match="record"):
        _compiled(model, params, y0, h, 5, 6)


def test_a_run_alone_equals_the_run_in_a_batch():
    """Bit for bit: a run integrated alone (lane 0 of a padded block) and the same run
    at positions 0, 37 and 66 of a batch of 70 (two blocks of 64 lanes)."""
    model = _models()["ziegler-cubic"]
    params, y0, h = _batch(model, 70)
    end, path = _compiled(model, params, y0, h, 200, 200)
    for i in (0, 37, 66):
        one_end, one_path = _compiled(model, params.take([i]), y0[:, [i]], h[[i]], 200, 200)
        np.testing.assert_array_equal(one_end[:, 0], end[:, i])
        np.testing.assert_array_equal(one_path[..., 0], path[..., i])


def test_a_run_that_blows_up_leaves_the_others_alone():
    """Started past the cubic model's det M = 0 the run ends non-finite, as in numpy;
    its neighbours' numbers are those they have without it."""
    model = _models()["ziegler-cubic"]
    params, y0, h = _batch(model, 3)
    y0[:, 1] = [0.0, 3.0, 0.0, 0.0]
    end, _ = _compiled(model, params, y0, h, 100)
    assert not np.isfinite(end[:, 1]).all()
    keep = [0, 2]
    clean, _ = _compiled(model, params.take(keep), y0[:, keep], h[keep], 100)
    np.testing.assert_array_equal(end[:, keep], clean)


@pytest.mark.slow  # the chain-3 flow kernel (compiled by the slow run)
def test_flow_is_rk4_of_the_model():
    """Independent of the numpy flow: one orbit stretch against DOP853 (rtol 1e-11);
    RK4 at h = 0.01 over 3 s errs O(h^4) ~ 1e-8, far above rounding, far below 1e-5."""
    model = _models()["chain3"]
    params, y0, _ = _batch(model, 1)
    end, _ = _compiled(model, params, y0, np.array([0.01]), 300)
    run = solve_ivp(lambda t, y: model.derivative(params, y[:, None])[:, 0], (0.0, 3.0), y0[:, 0],
                    method="DOP853", rtol=1e-11, atol=1e-13)  # fmt: skip
    np.testing.assert_allclose(end[:, 0], run.y[:, -1], rtol=0, atol=1e-6)


def test_the_module_is_the_model_s_own_code_cached_by_digest():
    """The kernel's equations are the model's generated lane code, printed verbatim;
    the module is one cached object per model, another model has another."""
    model = _models()["ziegler-cubic"]
    source, _ = model.numba_source()
    assert source in numba_flow.flow_source(model)
    assert numba_flow.flow_module(model) is numba_flow.flow_module(model)
    assert numba_flow.flow_module(model) is not numba_flow.flow_module(_models()["ziegler-exact"])
    numba_flow.warm_up([model])  # loads it (compiled by the tests above)


def test_kernels_cached_looks_for_the_file_before_printing(tmp_path, monkeypatch):
    """The flow's module file first (as the integrator's check): a cache without it is
    not cached, and the module is neither printed nor loaded to find that out."""
    from pipeline.models import codecache

    model = _models()["ziegler-cubic"]
    numba_flow.warm_up([model])
    assert numba_flow.kernels_cached([model])

    def printing(*_args, **_kwargs):
        raise AssertionError("printed the flow module")

    monkeypatch.setattr(numba_flow, "flow_source", printing)
    monkeypatch.setattr(codecache, "cache_root", lambda: tmp_path)
    assert not numba_flow.kernels_cached([model])


def test_the_flow_shares_the_engine_s_kernel_header():
    """Sizes, stage tables, rows, lane code and stage loops come from the one printer
    (numba_codegen.kernel_header) the engine's kernel and the bench's bare one use."""
    from pipeline.bench_reference import bare_kernel_source
    from pipeline.engines import numba_codegen

    model = _models()["ziegler-cubic"]
    header = numba_codegen.kernel_header(model, numba_codegen.StepLayout)
    for source in (numba_flow.flow_source(model), bare_kernel_source(model)):
        assert header.text in source and header.stages in source
    own = numba_codegen.kernel_header(model, numba_codegen.Layout)
    assert own.text in numba_codegen.kernel_source(model) and own.stages in numba_codegen.kernel_source(model)


@pytest.mark.slow  # compiles a second flow kernel
def test_the_fused_stage_loop_equals_the_per_stage_loops(monkeypatch):
    """The two-bar flow's stages in one lane loop (numba_codegen.FUSED_STAGES_MAX) and in
    one loop per stage: the same end states and paths, bit for bit."""
    from pipeline.engines import numba_codegen

    model = _models()["ziegler-exact"]
    params, y0, h = _batch(model, 70)
    assert "for stage in range(STAGES)" not in numba_flow.flow_source(model)  # off by default
    per_stage = _compiled(model, params, y0, h, 200, 50)
    monkeypatch.setattr(numba_codegen, "FUSED_STAGES_MAX", numba_codegen.FUSED_STAGES_TRIAL)
    assert "for stage in range(STAGES)" in numba_flow.flow_source(model)
    fused = _compiled(model, params, y0, h, 200, 50)
    for a, b in zip(fused, per_stage, strict=True):
        np.testing.assert_array_equal(a, b)
