"""The cubic chain's O(N) mass solve (``codegen.quadratic_structure``,
``runtime.solve_quadratic``): M_ij = M0_ij (1 - (q_i - q_j)^2 / 2) solved from its
rank-3 generators, as accurate as the dense solve against a 40-digit reference, NaN
exactly where the dense solve's pivot test refuses the state, and used only where
the structure is derived (a chain whose lower M0 is not constant along its rows is
solved densely)."""

from __future__ import annotations

import itertools
import warnings
from pathlib import Path

import numpy as np
import pytest
import sympy
import user_chains  # tests/ is on sys.path
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from printed_kernels import derived_accelerations, mpmath_accelerations, printed_accelerations

from pipeline.models import codegen, get_model
from pipeline.models.model import Model
from pipeline.models.runtime import _pivots_above, rest_pivot_floors, solve_quadratic
from pipeline.models.spec import Lagrangian

EPS = np.finfo(float).eps
FLOOR = codegen.MASS_PIVOT_FLOOR
TIPS = (0.0, 1e3, 1e6)


def _lumped_rest(n: int, tip_mass: float, tip_inertia: float) -> np.ndarray:
    """M0 of the lumped column (docs/model.md): masses 2, ..., 2, 1 + 2 N tip_mass at the
    joints, a rotary inertia 2 N^3 tip_inertia at the tip, M0_ij = sum_k>=max(i,j) m_k."""
    masses = np.array([2.0] * (n - 1) + [1.0 + 2 * n * tip_mass])
    suffix = np.cumsum(masses[::-1])[::-1]
    rest = suffix[np.maximum.outer(np.arange(n), np.arange(n))]
    rest[-1, -1] += 2 * n**3 * tip_inertia
    return rest


def _mass(rest: np.ndarray, q: np.ndarray) -> np.ndarray:
    return rest * (1.0 - 0.5 * np.subtract.outer(q, q) ** 2)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(3, 16),
    amplitude=st.floats(0.01, 0.45),
    tip_mass=st.sampled_from((0.0, 0.3, 5.0, 1e3)),
    tip_inertia=st.sampled_from((0.0, 0.01, 1.0)),
    seed=st.integers(0, 2**16),
    offset=st.sampled_from((0.0, -4.0, 10.0, 30.0)),
)
def test_the_generator_solve_is_a_backward_stable_solve_of_the_formed_matrix(
    n, amplitude, tip_mass, tip_inertia, seed, offset
):
    """Against numpy's LU of the formed M (double precision, from the angle
    differences): within n cond(M) eps, the forward-error bound of a backward-stable
    solve, wherever M is positive definite; at any common angle ``offset`` too (M
    depends on the differences only: at the raw angles the generators cancelled,
    1e-10 relative at 30 rad)."""
    rng = np.random.default_rng(seed)
    rest = _lumped_rest(n, tip_mass, tip_inertia)
    q, f = offset + rng.uniform(-amplitude, amplitude, n), rng.uniform(-1, 1, n)
    floors = [float(x) for x in rest_pivot_floors([rest[i, j] for i in range(n) for j in range(i, n)], n, FLOOR)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = np.array(solve_quadratic(list(np.diag(rest)), list(rest[1:, 0]), floors, list(q), list(f)), dtype=float)
    mass = _mass(rest, q)
    # Near or past the singular set is the pivot test's subject (below); hypothesis
    # fails the test if it has to discard most examples.
    assume(np.linalg.eigvalsh(mass).min() > FLOOR * np.abs(mass).max())
    want = np.linalg.solve(mass, f)
    assert np.abs(got - want).max() <= n * np.linalg.cond(mass) * EPS * np.abs(want).max()


def _ldl_pivots(masses: np.ndarray) -> np.ndarray:
    """The LDL^T pivots (no pivoting) of each matrix (..., n, n), as far as they go (NaN
    after a zero pivot): where the dense test's threshold is near."""
    a = masses.copy()
    n = a.shape[-1]
    pivots = np.empty(a.shape[:-1])
    with np.errstate(all="ignore"):
        for k in range(n):
            pivots[..., k] = a[..., k, k]
            a[..., k + 1 :, k + 1 :] -= a[..., k + 1 :, k, None] * a[..., None, k, k + 1 :] / a[..., k, k, None, None]
    return pivots


def test_nan_exactly_where_the_dense_pivot_test_refuses_the_state():
    """The pivots are the dense LDL^T's (exact arithmetic), compared with the same
    floors (MASS_PIVOT_FLOOR x M0's pivots): over states from well inside the valid
    set to past the singular one (|q_i - q_j| near 2.34 rad for neighbours), the
    structured solve is NaN exactly where runtime's dense test fails, away from its
    threshold (a relative margin of 1e-6 around it: rounding may decide there)."""
    rng = np.random.default_rng(5)
    checked = {True: 0, False: 0}
    for n, tip_mass in itertools.product((3, 7, 12), (0.0, 2.0, 1e4)):
        rest = _lumped_rest(n, tip_mass, 0.0)
        upper = [rest[i, j] for i in range(n) for j in range(i, n)]
        floors = np.array([float(x) for x in rest_pivot_floors(upper, n, FLOOR)])
        for amplitude in (0.2, 0.8, 1.2, 1.6):
            q = rng.uniform(-amplitude, amplitude, (n, 200))
            f = rng.uniform(-1, 1, (n, 200))
            with np.errstate(all="ignore"):
                got = np.array(solve_quadratic(list(np.diag(rest)), list(rest[1:, 0]), list(floors), list(q), list(f)))
            masses = np.stack([_mass(rest, q[:, k]) for k in range(200)])
            dense = _pivots_above(masses, np.broadcast_to(floors, (200, n)), FLOOR)
            margin = np.abs(_ldl_pivots(masses) - floors) / np.diag(rest)
            clear = np.nan_to_num(margin, nan=np.inf).min(axis=1) > 1e-9  # away from the threshold
            nan = np.isnan(got).any(axis=0)
            assert (np.isnan(got).all(axis=0) == nan).all()  # a refused state is NaN in every acceleration
            np.testing.assert_array_equal(nan[clear], ~dense[clear])
            for valid in (True, False):
                checked[valid] += int((dense[clear] == valid).sum())
    assert checked[True] > 500 and checked[False] > 500  # both sides of the test were exercised


#: Largest angle (rad) of the accuracy states, by tip mass: a heavy tip makes the
#: truncated M0 (1 - (q_i - q_j)^2 / 2) indefinite at small angle differences (its
#: rank-3 heavy part 2 N tip_mass T has a negative eigenvalue of order h^2), where both
#: solves refuse the state; these keep M positive definite.
ACCURACY_ANGLES = {0.0: 0.4, 1e3: 0.02, 1e6: 0.0005}


def _check_kernel_accuracy(n_links: int) -> None:
    """The shipped cubic kernel (the O(N) solve and the split forcing) against a 40-digit
    solve of the derived equations: every parameter off its default, every heavy tip
    (at angles where M stays positive definite, ACCURACY_ANGLES), rates up to 2 rad/s:
    within the forward-error bound n cond(M) eps and within 4x of the dense kernel's
    worst error; and at angles that make a heavy tip's M indefinite, NaN in both."""
    model = get_model("chain", "cubic", n_links)
    assert "solve_quadratic(" in codegen.numpy_kernel_module(model.equations)
    tips = list(itertools.product(TIPS, TIPS)) * 2
    size = len(tips)
    rng = np.random.default_rng(n_links)
    params = model.batch(n=size, lam=1.7, mu=0.3, c=2.5, kappa=0.6, beta=1.8, gamma=-0.7, eta=0.25,
                         tip_mass=[t[0] for t in tips], tip_inertia=[t[1] for t in tips])  # fmt: skip
    angles = np.array([ACCURACY_ANGLES[t[0]] for t in tips])
    y = np.concatenate([rng.uniform(-1, 1, (n_links, size)) * angles, rng.uniform(-2, 2, (n_links, size))])
    structured = model.accelerations(params, y)
    dense, source = printed_accelerations(model, params, y, QUADRATIC_SOLVE_MIN=None)
    assert "solve_batch(" in source and "solve_quadratic(" not in source.split("def energy")[0]
    want, cond = mpmath_accelerations(model, params, y)
    scale = np.abs(want).max(axis=0)
    error = np.abs(structured - want).max(axis=0) / scale
    dense_error = np.abs(dense - want).max(axis=0) / scale
    assert np.isfinite(error).all() and np.isfinite(dense_error).all()
    assert np.all(error <= n_links * cond * EPS), (error, cond)
    assert error.max() <= 4 * max(dense_error.max(), n_links * EPS)
    y[:n_links] = rng.uniform(-0.4, 0.4, (n_links, size))  # indefinite for the heavy tips
    heavy = np.array([t[0] > 0 for t in tips])
    refused = np.isnan(model.accelerations(params, y)).all(axis=0)
    dense_refused = np.isnan(printed_accelerations(model, params, y, QUADRATIC_SOLVE_MIN=None)[0]).all(axis=0)
    np.testing.assert_array_equal(refused, dense_refused)
    assert refused[heavy].all() and not refused[~heavy].any()


@pytest.mark.slow  # derives the 7-link chain and solves 18 states at 40 digits: 3.5 s
def test_the_cubic_kernel_is_as_accurate_as_the_dense_solve_for_any_tip():
    _check_kernel_accuracy(codegen.QUADRATIC_SOLVE_CROSSOVER)


@pytest.mark.slow  # derivations of 12 and 20 links
@pytest.mark.parametrize("n_links", [12, 20])
def test_the_cubic_kernel_is_accurate_for_longer_chains(n_links):
    _check_kernel_accuracy(n_links)


def test_the_structure_is_derived_for_the_cubic_chain_and_not_the_exact_one():
    """The rule on the derived equations (3 links: cheap to derive): the cubic chain's
    truncated M has it, the exact chain's cos(q_i - q_j) does not."""
    structure = codegen.quadratic_structure(get_model("chain", "cubic", 3).equations)
    assert structure is not None and len(structure.diagonal) == 3 and len(structure.rows) == 2
    assert codegen.quadratic_structure(get_model("chain", "exact", 3).equations) is None


@pytest.mark.slow  # derives and prints the chains of 6 and 7 links: 5 s
def test_the_quadratic_solve_is_used_exactly_where_its_rule_holds():
    assert codegen.QUADRATIC_SOLVE_MIN == codegen.QUADRATIC_SOLVE_CROSSOVER
    n = codegen.QUADRATIC_SOLVE_CROSSOVER
    cubic = codegen.KernelExpressions(get_model("chain", "cubic", n).equations)
    assert cubic.quadratic is not None and not cubic.structured and cubic.structured_forcing is not None
    assert codegen.KernelExpressions(get_model("chain", "cubic", n - 1).equations).quadratic is None  # below it
    lane = get_model("chain", "cubic", n).numba_source()[0]
    assert "ldl_solve(" not in lane and "scratch[" not in lane  # printed inline, M never formed


# ------------------------------------------------------------ models of one's own


def _uneven_chain(n: int) -> Lagrangian:
    """Links of lengths 1, 2, 1, 2, ...: M0_ij = l_i l_j sum_k>=max(i,j) m_k, not constant
    along the rows of its lower triangle."""
    p = user_chains.parameters()
    masses = [sympy.Integer(2)] * (n - 1) + [p["m"]]
    return user_chains.chain(n, masses, [0] * n, p, lengths=[1 + (i % 2) for i in range(n)])


def _free_tip_chain(n: int) -> Lagrangian:
    """Unit links, masses 2, ..., 2, m: of the chain's form, M0 singular at m = 0."""
    return user_chains.free_tip_chain(n)


def _user_model(name: str, lagrangian) -> Model:
    return user_chains.user_model(name, lagrangian, "cubic", 7, Path(__file__), low=3)


def test_a_chain_of_uneven_links_lacks_the_structure():
    """Links of lengths 1, 2, 1: the truncated M keeps M0_ij (1 - (q_i - q_j)^2 / 2), but
    M0's lower triangle is not constant along its rows."""
    model = user_chains.user_model("unevenchain3", _uneven_chain, "cubic", 3, Path(__file__), low=3)
    assert codegen.quadratic_structure(model.equations) is None


@pytest.mark.slow  # derives a 7-link chain of one's own: 1.5 s
def test_a_chain_of_uneven_links_is_solved_densely_and_right():
    """The rule, not the chain's name: the truncated mass matrix keeps M0_ij (1 - (q_i -
    q_j)^2 / 2), but M0's lower triangle is not constant along its rows, so the dense
    solve is printed, and it gives the derived equations' answer."""
    model = _user_model("unevenchain", _uneven_chain)
    assert codegen.quadratic_structure(model.equations) is None
    assert codegen.KernelExpressions(model.equations).quadratic is None
    rng = np.random.default_rng(4)
    params = model.batch(n=4, lam=[0.5, 1.0, 2.0, 3.0], m=[0.1, 1.0, 10.0, 1e3])
    y = np.concatenate([rng.uniform(-0.3, 0.3, (7, 4)), rng.uniform(-1, 1, (7, 4))])
    got, want = model.accelerations(params, y), derived_accelerations(model, params, y)
    for k in range(4):
        np.testing.assert_allclose(got[:, k], want[:, k], rtol=1e-10, atol=1e-12 * np.abs(want[:, k]).max())


def test_a_zero_mass_gives_nan_accelerations_and_an_escape_not_a_traceback():
    """m = 0 makes M0 singular: that run's pivot floors are NaN, so its accelerations are
    NaN at every state (no division by zero done) and the numpy engine reports it
    escaped; the other runs match the derived equations."""
    from pipeline.engines.registry import get_engine
    from pipeline.engines.request import ObservationRequest
    from pipeline.engines.schedule import Schedule

    model = _user_model("freetipchain7", _free_tip_chain)
    assert codegen.KernelExpressions(model.equations).quadratic is not None
    params = model.batch(n=3, lam=0.5, m=[1.0, 0.0, 0.5])
    y = model.initial_state(3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        accelerations = model.accelerations(params, y)
    assert np.isnan(accelerations[:, 1]).all() and np.isfinite(accelerations[:, [0, 2]]).all()
    want = derived_accelerations(model, model.batch(n=2, lam=0.5, m=[1.0, 0.5]), y[:, [0, 2]])
    np.testing.assert_allclose(accelerations[:, [0, 2]], want, rtol=1e-12, atol=1e-15)
    out = get_engine("numpy")(model, params, y, Schedule(dt=np.full(3, 0.05), n_steps=np.full(3, 40)),
                              ObservationRequest(8, 0.2, 0.3, 2.0))  # fmt: skip
    assert np.isfinite(out["escape_time"][1]) and not np.isfinite(out["escape_time"][[0, 2]]).any()
