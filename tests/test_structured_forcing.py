"""The forcing's dense pair sums in O(N) (``codegen.structured_forcing``): split by
a rule from the derived equations and checked symbolically, used only where it
holds and pays, and the accelerations it gives as accurate as the dense forcing's
(40-digit reference), in the numpy kernel and in the numba lane code alike."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest
import sympy
from printed_kernels import mpmath_accelerations  # tests/ is on sys.path

from pipeline.models import codegen, get_model

EPS = np.finfo(float).eps
#: The tips of the comparisons: (tip_mass, tip_inertia).
TIPS = ((0.0, 0.0), (1e3, 0.0), (0.0, 1e3), (1e3, 1e3))


def _batch(model, n_links: int, size: int):
    """Every parameter off its default (gravity on), the TIPS in turn; large angles
    and nonzero velocities."""
    tips = [TIPS[k % len(TIPS)] for k in range(size)]
    params = model.batch(n=size, lam=1.7, mu=0.3, c=2.5, kappa=0.6, beta=1.8, gamma=-0.7, eta=0.25,
                         tip_mass=[t[0] for t in tips], tip_inertia=[t[1] for t in tips])  # fmt: skip
    rng = np.random.default_rng(n_links)
    y = np.concatenate([rng.uniform(-2.5, 2.5, (n_links, size)), rng.uniform(-2, 2, (n_links, size))])
    return params, y


def _lane_accelerations(model, params, y) -> np.ndarray:
    """q'' from the numba lane code (``lane_constants``, ``rate``) run as plain Python
    (njit a no-op), lane by lane."""
    source, count = model.numba_source()
    fake = types.ModuleType("numba")
    fake.njit = lambda *args, **kwargs: lambda f: f  # type: ignore[attr-defined]
    namespace: dict = {"numba": fake, "np": np, "math": math}
    exec(compile(source, f"<{model.key} lane>", "exec"), namespace)
    n, size = model.n_dof, y.shape[1]
    arrays = [np.broadcast_to(v, (size,)) for v in params.arrays(model.parameter_names)]
    w = np.zeros((3 * n + count, size))
    w[: 2 * n] = y
    scratch = np.zeros((n, n + 1))
    for lane in range(size):
        namespace["lane_constants"](np.array([v[lane] for v in arrays]), w, lane, 3 * n)
        namespace["rate"](w, lane, 0, 2 * n, 3 * n, scratch)
    return w[2 * n : 3 * n]


def _errors(n_links: int, size: int = 8) -> dict[str, np.ndarray]:
    """Per state, relative (max norm) differences: the split kernel (numpy) and the
    dense-forcing kernel against the 40-digit reference, against each other, and the
    lane code against the numpy kernel; and n cond(M) eps."""
    from printed_kernels import printed_accelerations

    model = get_model("chain", "exact", n_links)
    params, y = _batch(model, n_links, size)
    split, source = printed_accelerations(model, params, y)
    dense, dense_source = printed_accelerations(model, params, y, STRUCTURED_FORCING_MIN=None)
    assert "ps0_" in source and "ps0_" not in dense_source  # the O(N) pair sums, and not
    want, cond = mpmath_accelerations(model, params, y)
    scale = np.abs(want).max(axis=0)

    def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.abs(a - b).max(axis=0) / scale

    lane = _lane_accelerations(model, params, y)
    return {"split": relative(split, want), "dense": relative(dense, want), "split_dense": relative(split, dense),
            "lane_numpy": relative(lane, split), "bound": n_links * cond * EPS}  # fmt: skip


def _check(n_links: int) -> None:
    """Each kernel within the forward-error bound of a backward-stable computation,
    n cond(M) eps, of the reference; the split one's worst within a small factor (4)
    of the dense forcing's worst (two roundings of the same sums); the lane code
    as the numpy kernel within the same bound (the same printed arithmetic in another
    order, with lane_trig's sines and cosines, within 2 ulp of numpy's: 3e-12 seen at
    cond(M) ~ 1e4)."""
    e = _errors(n_links)
    assert np.all(e["split"] <= e["bound"]) and np.all(e["dense"] <= e["bound"]), e
    assert e["split"].max() <= 4 * max(e["dense"].max(), n_links * EPS), e
    assert np.all(e["split_dense"] <= e["bound"]), e
    assert np.all(e["lane_numpy"] <= e["bound"]), e


def test_split_accelerations_are_as_accurate_as_the_dense_forcing():
    _check(5)


@pytest.mark.slow
@pytest.mark.parametrize("n_links", [10, 20])
def test_split_accelerations_are_accurate_for_longer_chains(n_links):
    _check(n_links)


def _links(term: sympy.Expr, eq) -> set[int]:
    q, v = eq.lagrangian.coordinates, eq.lagrangian.velocities
    index = {x: k for k, x in enumerate(q)} | {x: k for k, x in enumerate(v)}
    return {index[s] for s in term.free_symbols if s in index}


def _check_remainder(n: int) -> None:
    """The exact chain (tip mass, tip inertia, gravity, air damping): the centrifugal
    sums (rows sin q, cos q against cos q v^2, sin q v^2) and the air damping's (cos q,
    sin q against cos q v, sin q v) become pair sums whose K = D A D^T is diagonal
    (N - 1 entries: m_2, ..., m_N); what remains of row i touches only links i - 1, i,
    i + 1 (springs, dampers) and the tip N (the follower load), and has, by a hand
    count of the rule, 11 terms in the first row (3 spring, 3 damper, 2 load, 2
    gravity terms and the air damping's m_1 v_1, which K = diag(0, ...) leaves out),
    10 in the inner rows (3 + 3 springs and dampers, 2 load, 2 gravity) and 6 in the
    last (no load): 10 N - 3."""
    eq = get_model("chain", "exact", n).equations
    split = codegen.structured_forcing(eq)
    assert split is not None
    q, v = codegen.LINK_Q, codegen.LINK_V
    patterns = {(pair.row, pair.column) for pair in split.sums}
    assert patterns == {(sympy.sin(q), v**2 * sympy.cos(q)), (sympy.cos(q), v**2 * sympy.sin(q)),
                        (sympy.cos(q), v * sympy.cos(q)), (sympy.sin(q), v * sympy.sin(q))}  # fmt: skip
    for pair in split.sums:
        assert all(i == j for i, j, _ in pair.band) and len(pair.band) == n - 1  # K = diag(0, m_2, ..., m_N)
    for i, row in enumerate(split.remainder):
        for term in sympy.Add.make_args(row):
            assert _links(term, eq) <= {i - 1, i, i + 1, n - 1}, (i, term)
            assert not any(term.has(x**2) for x in eq.lagrangian.velocities)  # no centrifugal term left
    assert [len(sympy.Add.make_args(row)) for row in split.remainder] == [11] + [10] * (n - 2) + [6]


def test_the_split_leaves_an_o_n_remainder_and_four_pair_sums():
    _check_remainder(5)


@pytest.mark.slow  # the 10-link derivation
def test_the_remainder_grows_linearly():
    _check_remainder(10)


def test_the_split_is_used_exactly_where_its_rule_holds():
    assert codegen.STRUCTURED_FORCING_MIN == codegen.STRUCTURED_FORCING_CROSSOVER
    assert codegen.PRINTER_DEFAULTS["STRUCTURED_FORCING_MIN"] == codegen.STRUCTURED_FORCING_MIN
    assert codegen.KernelExpressions(get_model("chain", "exact", 5).equations).structured_forcing is not None
    below = get_model("chain", "exact", codegen.STRUCTURED_FORCING_CROSSOVER - 1).equations
    assert codegen.KernelExpressions(below).structured_forcing is None
    cubic = get_model("chain", "cubic", 5).equations  # no cosine structure: the forcing as it is
    assert codegen.KernelExpressions(cubic).structured_forcing is None


def test_the_symbolic_check_knows_pythagoras_and_nothing_more():
    q1, q2 = sympy.symbols("q1 q2", real=True)
    s, c = sympy.sin, sympy.cos
    assert codegen._vanishes(s(q1) ** 2 * s(q2) ** 3 + c(q1) ** 2 * s(q2) ** 3 - s(q2) * (1 - c(q2) ** 2), [q1, q2])
    assert codegen._vanishes(s(q1 - q2) - s(q1) * c(q2) + c(q1) * s(q2), [q1, q2])
    assert not codegen._vanishes(s(q1 - q2) - s(q1) * c(q2), [q1, q2])
    assert not codegen._vanishes(s(q1) ** 2 + c(q1) ** 2, [q1, q2])


def test_the_dependency_order_keeps_an_ordered_program_and_fixes_another():
    a, b, c, x = sympy.symbols("a b c x")
    ordered = [(a, x + 1), (b, a * 2), (c, a + b)]
    assert codegen._in_dependency_order(ordered) == ordered
    assert codegen._in_dependency_order([(c, a + b), (a, x + 1), (b, a * 2)]) == ordered


@pytest.mark.slow  # one numba compilation per chain
@pytest.mark.parametrize("n_links", [5, 10])
def test_split_numba_kernel_agrees_with_the_numpy_engine(n_links):
    """The engines with the split forcing (light and heavy tips, gravity, air
    damping): to the project's 1e-9 relative."""
    pytest.importorskip("numba")
    from test_structured_engine import REQUEST, _runs, assert_same

    from pipeline.engines.numba_engine import numba_engine
    from pipeline.engines.registry import get_engine

    model = get_model("chain", "exact", n_links)
    assert "ps0_" in model.numba_source()[0]
    rng = np.random.default_rng(36 + n_links)
    n = 24
    tips = np.array([TIPS[k % len(TIPS)] for k in range(n)])
    params, y0, schedule = _runs(model, n, rng, tips[:, 0], tips[:, 1])
    fast = numba_engine(model, params, y0, schedule, REQUEST)
    assert_same(fast, get_engine("numpy")(model, params, y0, schedule, REQUEST))
