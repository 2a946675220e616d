"""The exact chain's O(N) mass solve (``codegen.rest_inverse``, ``runtime.solve_cosine``):
alpha = M0^-1 derived in closed form, as accurate as the dense solve against a
40-digit reference for any tip, used only where its rule holds, and NaN (an escape,
never a traceback) where a user model's M0 is not positive definite."""

from __future__ import annotations

import itertools
import warnings
from pathlib import Path

import numpy as np
import pytest
import sympy
import user_chains  # tests/ is on sys.path
from printed_kernels import derived_accelerations, mpmath_accelerations  # tests/ is on sys.path

from pipeline.models import codegen, get_model
from pipeline.models.model import Model
from pipeline.models.runtime import positive_reciprocals
from pipeline.models.spec import Lagrangian

EPS = np.finfo(float).eps
#: The heavy tips of the chain's ranges (tip_mass, tip_inertia up to spec.PARAMETER_LIMIT).
TIPS = (0.0, 1e3, 1e6)


def _dense_accelerations(model, params, y) -> np.ndarray:
    """The numpy kernel printed (not cached) with the dense solve, at the states y."""
    from printed_kernels import printed_accelerations

    accelerations, source = printed_accelerations(model, params, y, STRUCTURED_SOLVE_MIN=None)
    assert "solve_cosine(" not in source.split("def energy")[0]
    return accelerations


def _check_accuracy(n_links: int) -> None:
    """Large angles, nonzero velocities, every parameter off its default, every heavy
    tip: the structured kernel's relative error (max norm) is within the forward-error
    bound of a backward-stable solve, n cond(M) eps (the forcing is a sum of O(n)
    rounded terms, M a = F solved stably: relative backward error O(n eps)), and its
    worst error over the batch is within a small factor (4) of the dense solve's worst
    where that gives a number (two backward-stable computations rounding differently:
    state by state their errors scatter by up to ~10x either way)."""
    model = get_model("chain", "exact", n_links)
    tips = list(itertools.product(TIPS, TIPS)) * 2
    size = len(tips)
    rng = np.random.default_rng(n_links)
    params = model.batch(n=size, lam=1.7, mu=0.3, c=2.5, kappa=0.6, beta=1.8, gamma=-0.7, eta=0.25,
                         tip_mass=[t[0] for t in tips], tip_inertia=[t[1] for t in tips])  # fmt: skip
    y = np.concatenate([rng.uniform(-2.5, 2.5, (n_links, size)), rng.uniform(-2, 2, (n_links, size))])
    assert model.kernel.CONSTANTS[-1] == f"au{n_links - 2}"  # the shipped kernel is the structured one
    structured, dense = model.accelerations(params, y), _dense_accelerations(model, params, y)
    want, cond = mpmath_accelerations(model, params, y)
    scale = np.abs(want).max(axis=0)
    error = np.abs(structured - want).max(axis=0) / scale
    dense_error = np.abs(dense - want).max(axis=0) / scale
    assert np.all(error <= n_links * cond * EPS), (error, cond)
    finite = np.isfinite(dense_error)  # the dense solve's pivot floor refuses tip_mass 1e6 (NaN)
    assert error[finite].max() <= 4 * max(dense_error[finite].max(), n_links * EPS)


def test_structured_accelerations_are_as_accurate_as_the_dense_solve_for_any_tip():
    _check_accuracy(5)


@pytest.mark.slow
@pytest.mark.parametrize("n_links", [8, 20])
def test_structured_accelerations_are_accurate_for_longer_chains(n_links):
    _check_accuracy(n_links)


@pytest.mark.slow  # the 40-link derivation alone takes about 80 s
def test_structured_accelerations_are_accurate_for_forty_links():
    _check_accuracy(40)


def test_alpha_is_derived_in_closed_form_without_cancellation():
    """alpha M0 = I symbolically (the chain with its tip mass and inertia); the pivots
    (the masses, the trailing block's determinant) are sums of positive terms."""
    eq = get_model("chain", "exact", 5).equations
    inverse = codegen.rest_inverse(eq)
    assert inverse is not None and len(inverse.pivots) == 4 and len(inverse.checks) == 1
    for pivot in inverse.pivots:
        assert all(c > 0 for c in sympy.Poly(pivot, *sorted(pivot.free_symbols, key=str) or [sympy.Dummy()]).coeffs())
    values = {s: 1 / p for s, p in zip(inverse.symbols, inverse.pivots, strict=True)}
    n = 5
    alpha = sympy.zeros(n, n)
    for i in range(n):
        alpha[i, i] = inverse.diagonal[i].xreplace(values)
        if i < n - 1:
            alpha[i, i + 1] = alpha[i + 1, i] = inverse.upper[i].xreplace(values)
    rest = eq.mass.subs({x: 0 for x in eq.lagrangian.coordinates})
    assert (alpha * rest).applyfunc(sympy.cancel) == sympy.eye(n)


# ------------------------------------------------------------ models of one's own


def _free_tip_chain(n: int) -> Lagrangian:
    """Masses 2, ..., 2, m: of the chain's form, M0 singular at m = 0."""
    return user_chains.free_tip_chain(n)


def _wheel_chain(n: int) -> Lagrangian:
    """A rotary inertia m on link 2: still M_ij = M0_ij cos(q_i - q_j), but K = D M0 D^T
    has a 2x2 block inside, so alpha = M0^-1 is not tridiagonal."""
    p = user_chains.parameters()
    return user_chains.chain(n, [sympy.Integer(2)] * (n - 1) + [sympy.Integer(1)], [0, p["m"]] + [0] * (n - 2), p)


def _user_model(name: str, lagrangian) -> Model:
    return user_chains.user_model(name, lagrangian, "exact", 5, Path(__file__))


def test_the_structured_solve_is_used_exactly_where_its_rule_holds():
    assert codegen.STRUCTURED_SOLVE_MIN == codegen.STRUCTURED_SOLVE_CROSSOVER == 5
    assert codegen.KernelExpressions(get_model("chain", "exact", 5).equations).structured
    assert not codegen.KernelExpressions(get_model("chain", "exact", 4).equations).structured  # below the crossover
    cubic = get_model("chain", "cubic", 5).equations
    assert not codegen.has_cosine_structure(cubic) and not codegen.KernelExpressions(cubic).structured
    assert codegen.rest_inverse(get_model("chain", "exact", 5).equations) is not None


def test_a_model_whose_rest_inverse_is_not_tridiagonal_is_solved_densely():
    """The generic rule, not the chain's name: a rotary inertia on an inner link keeps
    the cosine structure but not alpha's band, so the dense solve is printed; its
    D M0 D^T is still tridiagonal, so the forcing's pair sums still split (the two rules
    are independent); and the kernel gives the derived M and F's answer."""
    model = _user_model("wheelchain", _wheel_chain)
    eq = model.equations
    assert codegen.has_cosine_structure(eq) and codegen.rest_inverse(eq) is None
    expressions = codegen.KernelExpressions(eq)
    assert not expressions.structured and expressions.structured_forcing is not None
    rng = np.random.default_rng(3)
    params = model.batch(n=4, lam=[0.5, 1.0, 2.0, 3.0], m=[0.1, 1.0, 1e3, 1e5])
    y = rng.uniform(-1.5, 1.5, (10, 4))
    got, want = model.accelerations(params, y), derived_accelerations(model, params, y)
    for k in range(4):
        np.testing.assert_allclose(got[:, k], want[:, k], rtol=1e-10, atol=1e-12 * np.abs(want[:, k]).max())


def test_a_zero_mass_gives_nan_accelerations_and_an_escape_not_a_traceback():
    """The free tip mass m = 0 makes M0 singular: the structured kernel's constants
    are NaN on that run only (no division by zero is done), its accelerations NaN,
    and the numpy engine reports it escaped; the other runs are untouched."""
    from pipeline.engines.registry import get_engine
    from pipeline.engines.request import ObservationRequest
    from pipeline.engines.schedule import Schedule

    model = _user_model("freetipchain", _free_tip_chain)
    assert codegen.KernelExpressions(model.equations).structured
    params = model.batch(n=3, lam=0.5, m=[1.0, 0.0, 0.5])
    y = model.initial_state(3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no division-by-zero warning either
        accelerations = model.accelerations(params, y)
    assert np.isnan(accelerations[:, 1]).all() and np.isfinite(accelerations[:, [0, 2]]).all()
    out = get_engine("numpy")(model, params, y, Schedule(dt=np.full(3, 0.05), n_steps=np.full(3, 40)),
                              ObservationRequest(8, 0.2, 0.3, 2.0))  # fmt: skip
    assert np.isfinite(out["escape_time"][1]) and not np.isfinite(out["escape_time"][[0, 2]]).any()


def test_positive_reciprocals_give_nan_where_any_pivot_is_not_positive():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = positive_reciprocals([np.array([2.0, 0.0, 4.0, np.nan]), 4.0], [np.array([1.0, 1.0, -1.0, 1.0])])
    np.testing.assert_array_equal(got[0], [0.5, np.nan, np.nan, np.nan])
    np.testing.assert_array_equal(got[1], [0.25, np.nan, np.nan, np.nan])
    assert positive_reciprocals([2.0], [])[0] == 0.5
