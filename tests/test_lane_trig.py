"""The numba lane code's sin and cos (``pipeline.models.lane_trig``): within 2 ulp of
libm over the whole domain (near their zeros, far below the argument's resolution)
when compiled strictly, sines of the angle to its last bit when inlined with the
kernels' flags, NaN outside the domain, and printed only into the exact models'
lane code."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.engines import numba_codegen
from pipeline.models import codegen, get_model, lane_trig

numba = pytest.importorskip("numba")

#: Agreement with libm (numpy's sin and cos), in units in the last place of the result.
ULP = 2.0
#: Where the result is within ~1e-10 of zero (x within that of a multiple of pi / 2)
#: its last places are the reduction's: there the absolute error is measured against
#: the argument's own resolution, ulp(x), instead (2.2e-15 of it measured).
ARGUMENT_ULP = 1e-12


def _within(got: np.ndarray, want: np.ndarray, x: np.ndarray) -> bool:
    error = np.abs(got - want)
    near_zero = np.abs(want) < 1e-9
    return bool(
        np.all(
            (error <= ULP * np.spacing(np.abs(want))) | (near_zero & (error <= ARGUMENT_ULP * np.spacing(np.abs(x))))
        )
    )


def _loop(flags: str):
    """lane_sin and lane_cos inlined into one loop compiled with ``flags`` (njit's
    fastmath argument as printed), as a kernel inlines them into its rate."""
    code = lane_trig.source() + (
        f"@numba.njit(error_model='numpy', fastmath={flags})\n"
        "def loop(x, s, c):\n"
        "    for i in range(x.size):\n"
        "        s[i] = lane_sin(x[i])\n"
        "        c[i] = lane_cos(x[i])\n"
    )
    namespace = {"numba": numba, "math": math, "np": np}
    exec(compile(code, "<lane_trig loop>", "exec"), namespace)
    return namespace["loop"]


def _ulps(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    return np.abs(got - want) / np.spacing(np.abs(want))


def _points() -> np.ndarray:
    """Random angles at every scale up to the domain's edge, and the hard cases of the
    reduction: near multiples of pi / 4 (octant edges, zeros of sin and cos) up to
    k = 10^6, tiny and subnormal angles."""
    rng = np.random.default_rng(11)
    scales = [1.0, 4.0, 30.0, 1e3, 1e5, 1e7, 0.999 * lane_trig.DOMAIN]
    random = np.concatenate([rng.uniform(-s, s, 20_000) for s in scales])
    k = np.concatenate([np.arange(-200, 201), rng.integers(-(10**6), 10**6, 4000)])
    edges = np.concatenate([k * (np.pi / 4) + d for d in (0.0, 1e-12, -1e-9)])
    tiny = np.array([1e-300, 5e-324, -2e-310, 1e-8, -3e-5, 0.0, -0.0])
    return np.concatenate([random, edges, tiny])


def test_sin_and_cos_are_within_two_ulp_of_libm_over_the_domain():
    """Compiled strictly (no reassociation: the three-part reduction as written)."""
    x = _points()
    sine, cosine = np.empty_like(x), np.empty_like(x)
    _loop("False")(x, sine, cosine)
    assert _within(sine, np.sin(x), x) and _within(cosine, np.cos(x), x)
    away = np.abs(np.sin(x)) > 1e-9
    assert _ulps(sine[away], np.sin(x[away])).max() <= ULP
    assert np.array_equal(np.signbit(sine[x == 0]), np.signbit(x[x == 0]))  # sin(-0) = -0


def test_inlined_with_the_kernels_flags_they_are_sines_of_the_angle_to_its_last_bit():
    """The engine's kernels reassociate (``numba_codegen.FASTMATH``), which may fold the
    reduction into one product by fl(pi / 4): the error is then bounded by the angle's
    own rounding, |error| <= 2 ulp(result) + ulp(x) / 2 (the module docstring derives
    0.2 ulp(x)), at every scale of the domain."""
    x = _points()
    sine, cosine = np.empty_like(x), np.empty_like(x)
    _loop(numba_codegen.fastmath_flags(True))(x, sine, cosine)
    for got, want in ((sine, np.sin(x)), (cosine, np.cos(x))):
        bound = ULP * np.spacing(np.abs(want)) + 0.5 * np.spacing(np.abs(x))
        assert np.all(np.abs(got - want) <= bound)


def test_outside_the_domain_and_for_nan_or_inf_the_result_is_nan():
    x = np.array([lane_trig.DOMAIN, -lane_trig.DOMAIN, 1e12, -1e300, np.inf, -np.inf, np.nan])
    for flags in ("False", numba_codegen.fastmath_flags(True)):  # never 'nnan': NaN survives the kernel's flags
        sine, cosine = np.empty_like(x), np.empty_like(x)
        _loop(flags)(x, sine, cosine)
        assert np.isnan(sine).all() and np.isnan(cosine).all()


def test_plain_python_gives_the_same_numbers():
    """The source runs unchanged in Python (as bench_flops counts it): the same
    arithmetic, so the same numbers as compiled strictly."""
    namespace = {"numba": type("fake", (), {"njit": staticmethod(lambda *a, **k: lambda f: f)}), "math": math, "np": np}
    exec(lane_trig.source(), namespace)
    x = np.random.default_rng(3).uniform(-50, 50, 500)
    sine, cosine = np.empty_like(x), np.empty_like(x)
    _loop("False")(x, sine, cosine)
    assert np.array_equal(sine, [namespace["lane_sin"](v) for v in x])
    assert np.array_equal(cosine, [namespace["lane_cos"](v) for v in x])


def test_only_the_lane_code_of_models_with_sines_calls_them():
    """The exact models' numba rate takes its sines and cosines from lane_trig (one
    lane_sincos where it needs both of one argument) and defines them once; no libm sin
    or cos is left in it. The cubic models have none; the numpy kernels keep numpy's."""
    exact = get_model("chain", "exact", 3).numba_source()[0]
    rate = exact[exact.index("def rate(") :]
    assert rate.count("lane_sincos(") == 3 and "math.sin(" not in rate and "math.cos(" not in rate
    assert all(exact.count(f"def {name}(") == 1 for name in lane_trig.FUNCTIONS.values())
    two_bar = get_model("ziegler", "exact").numba_source()[0]
    rate = two_bar[two_bar.index("def rate(") :]  # sin q1, sin q2 alone; sin and cos of q1 - q2
    assert rate.count("lane_sin(") == 2 and rate.count("lane_sincos(") == 1 and "lane_cos(" not in rate
    assert not lane_trig.uses(get_model("chain", "cubic", 3).numba_source()[0])
    assert "lane_" not in codegen.numpy_kernel_module(get_model("chain", "exact", 3).equations)


def test_sincos_is_sin_and_cos():
    """lane_sincos(x) returns exactly (lane_sin(x), lane_cos(x)): the same arithmetic."""
    x = _points()
    namespace = {"numba": numba, "math": math, "np": np}
    exec(lane_trig.source(), namespace)
    for value in x[:: max(1, len(x) // 3000)]:
        assert namespace["lane_sincos"](value) == (namespace["lane_sin"](value), namespace["lane_cos"](value))


def _scaled_sine(n: int):
    """One pendulum (gravity: sin q1) with a force lam sin(m q1), m a parameter: the
    argument m q1 is no angle (m up to 1e6 times q1 may leave lane_trig's domain)."""
    import sympy
    import user_chains  # tests/ is on sys.path

    from pipeline.models.spec import Lagrangian, coordinate_symbols

    p = user_chains.parameters()
    (q,), (v,) = coordinate_symbols(1)
    return Lagrangian((q,), (v,), p, v**2 / 2, 1 - sympy.cos(q), v**2 / 20, (p["lam"] * sympy.sin(p["m"] * q),))


def test_a_sine_of_a_scaled_angle_keeps_libm():
    """Only angles (coordinates and small integer combinations of them, within the
    escape radius) get lane_trig: sin(m q1) of a model of one's own, m a parameter,
    keeps libm's sine (hostile 58: m = 1e9 put the argument past DOMAIN, NaN in numba,
    a number in numpy), while sin q1 beside it is lane_trig's."""
    from pathlib import Path

    import sympy
    import user_chains

    model = user_chains.user_model("scaledsine", _scaled_sine, "exact", 1, Path(__file__), low=1)
    lane = model.numba_source()[0]
    rate = lane[lane.index("def rate(") :]
    assert rate.count("math.sin(") == 1 and rate.count("lane_sin(") == 1
    q1, q2, k = sympy.symbols("q1 q2 k", real=True)
    angles = frozenset({q1, q2})
    assert codegen.is_angle(q1 - 2 * q2 + 0.5, angles) and not codegen.is_angle(k * q1, angles)
    assert not codegen.is_angle(101 * q1, angles) and not codegen.is_angle(q1 + 2e6, angles)
