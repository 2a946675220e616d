"""Tests of pipeline.engines.tableau: the classical RK4 tableau satisfies the consistency
invariants and every Butcher order condition up to order 4 (and not all of order 5),
and a malformed tableau is refused with ValueError.

The order conditions are the eight rooted-tree conditions of order <= 4
(Hairer, Norsett and Wanner, Solving ODEs I, table II.2.2), evaluated in exact
rational arithmetic from the tableau's float coefficients."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from pipeline.engines.numpy_engine import rk_step
from pipeline.engines.tableau import RK4, ButcherTableau
from pipeline.models import get_model


def _full_a(tableau: ButcherTableau) -> np.ndarray:
    """The strictly lower-triangular (s, s) matrix of a."""
    s = tableau.stages
    a = np.zeros((s, s))
    for i, row in enumerate(tableau.a):
        a[i, : len(row)] = row
    return a


def _rationals(tableau: ButcherTableau) -> tuple[list[list[Fraction]], list[Fraction], list[Fraction]]:
    """a, b, c as Fractions (limit_denominator recovers 1/6, 1/3 from their doubles)."""
    s = tableau.stages

    def q(x: float) -> Fraction:
        return Fraction(x).limit_denominator(10**6)

    a = [[q(tableau.a[i][j]) if j < i else Fraction(0) for j in range(s)] for i in range(s)]
    return a, [q(x) for x in tableau.b], [q(x) for x in tableau.c]


# --- invariants -----------------------------------------------------------------------


def test_rk4_weights_sum_to_one() -> None:
    assert sum(RK4.b) == pytest.approx(1.0, abs=1e-15)


def test_rk4_rows_of_a_sum_to_c() -> None:
    a = _full_a(RK4)
    np.testing.assert_allclose(a.sum(axis=1), RK4.c, rtol=0, atol=1e-15)


def test_rk4_is_explicit_with_four_stages() -> None:
    a = _full_a(RK4)
    assert RK4.stages == 4 == len(RK4.c) == len(RK4.a)
    assert np.all(np.triu(a) == 0.0), "a must be strictly lower triangular"
    assert [len(row) for row in RK4.a] == [0, 1, 2, 3]
    assert RK4.c[0] == 0.0


def test_rk4_coefficients_are_kuttas() -> None:
    """The 1901 values: c = (0, 1/2, 1/2, 1), b = (1, 2, 2, 1)/6, a = diag(1/2, 1/2, 1)."""
    a, b, c = _rationals(RK4)
    half = Fraction(1, 2)
    assert c == [0, half, half, 1]
    assert b == [Fraction(1, 6), Fraction(1, 3), Fraction(1, 3), Fraction(1, 6)]
    expected = [[0] * 4, [half, 0, 0, 0], [0, half, 0, 0], [0, 0, 1, 0]]
    assert a == expected


# --- order conditions -----------------------------------------------------------------


def _order_conditions(tableau: ButcherTableau) -> dict[str, tuple[Fraction, Fraction]]:
    """(value, required) for each rooted tree of order <= 4."""
    a, b, c = _rationals(tableau)
    s = tableau.stages
    r = range(s)
    ac = [sum(a[i][j] * c[j] for j in r) for i in r]  # (A c)_i
    ac2 = [sum(a[i][j] * c[j] ** 2 for j in r) for i in r]  # (A c^2)_i
    aac = [sum(a[i][j] * ac[j] for j in r) for i in r]  # (A A c)_i
    return {
        "sum b = 1": (sum(b), Fraction(1)),
        "sum b c = 1/2": (sum(b[i] * c[i] for i in r), Fraction(1, 2)),
        "sum b c^2 = 1/3": (sum(b[i] * c[i] ** 2 for i in r), Fraction(1, 3)),
        "sum b a c = 1/6": (sum(b[i] * ac[i] for i in r), Fraction(1, 6)),
        "sum b c^3 = 1/4": (sum(b[i] * c[i] ** 3 for i in r), Fraction(1, 4)),
        "sum b c a c = 1/8": (sum(b[i] * c[i] * ac[i] for i in r), Fraction(1, 8)),
        "sum b a c^2 = 1/12": (sum(b[i] * ac2[i] for i in r), Fraction(1, 12)),
        "sum b a a c = 1/24": (sum(b[i] * aac[i] for i in r), Fraction(1, 24)),
    }


@pytest.mark.parametrize("condition", list(_order_conditions(RK4)))
def test_rk4_satisfies_order_condition(condition: str) -> None:
    value, required = _order_conditions(RK4)[condition]
    assert value == required, f"{condition}: got {value}"


def test_rk4_order_conditions_hold_in_floating_point() -> None:
    """The same eight conditions from the float coefficients directly, to 1e-15."""
    a = _full_a(RK4)
    b = np.array(RK4.b)
    c = np.array(RK4.c)
    values = [
        (b.sum(), 1.0),
        (b @ c, 1 / 2),
        (b @ c**2, 1 / 3),
        (b @ a @ c, 1 / 6),
        (b @ c**3, 1 / 4),
        (b @ (c * (a @ c)), 1 / 8),
        (b @ a @ c**2, 1 / 12),
        (b @ a @ a @ c, 1 / 24),
    ]
    for got, want in values:
        assert got == pytest.approx(want, abs=1e-15)


def test_rk4_is_not_fifth_order() -> None:
    """sum b c^4 = 5/24, not 1/5: the declared order 4 is the true order."""
    _, b, c = _rationals(RK4)
    assert RK4.order == 4
    assert sum(bi * ci**4 for bi, ci in zip(b, c, strict=True)) == Fraction(5, 24) != Fraction(1, 5)


# --- malformed tableaux ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("a", "b", "c", "what"),
    [
        (((), (1.0,)), (0.5, 0.5), (0.0,), "c has the wrong number of stages"),
        (((), (1.0,)), (1.0,), (0.0, 1.0), "b has the wrong number of stages"),
        (((),), (0.5, 0.5), (0.0, 1.0), "a has the wrong number of stages"),
        (((0.0,), (1.0,)), (0.5, 0.5), (0.0, 1.0), "implicit first row"),
        (((), (0.5, 0.5)), (0.5, 0.5), (0.0, 1.0), "row 1 has a diagonal entry"),
        (((), (0.5,)), (0.5, 0.5), (0.0, 1.0), "row 1 sums to 0.5, not c = 1"),
        (((), (1.0,)), (0.5, 0.5), (0.1, 1.0), "c[0] != 0 for an explicit method"),
        (((), (1.0,)), (0.5, 0.6), (0.0, 1.0), "b sums to 1.1"),
        (((), (1.0,)), (0.5, 0.5 + 1e-13), (0.0, 1.0), "b sums to 1 + 1e-13"),
    ],
)
def test_malformed_tableau_raises_value_error(a: tuple, b: tuple, c: tuple, what: str) -> None:
    with pytest.raises(ValueError):
        ButcherTableau(name="bad", order=2, a=a, b=b, c=c)


def test_well_formed_two_stage_tableau_is_accepted() -> None:
    heun = ButcherTableau(name="heun", order=2, a=((), (1.0,)), b=(0.5, 0.5), c=(0.0, 1.0))
    assert heun.stages == 2


# --- the stepping arithmetic uses the tableau -------------------------------------------


def test_rk_step_with_euler_tableau_is_one_euler_step() -> None:
    """With the one-stage tableau b = (1), rk_step is y + dt F(y) for the model's own
    right-hand side (checked here from the state rows: q' = v)."""
    euler = ButcherTableau(name="euler", order=1, a=((),), b=(1.0,), c=(0.0,))
    model = get_model("ziegler", "cubic")
    params = model.batch(lam=2.0, mu=0.3)
    y = model.initial_state(1, q1_0=0.2, q2_0=-0.1, v1_0=0.4, v2_0=0.3)
    dt = np.array([0.01])
    rk4_y = rk_step(model, params, y, dt)
    euler_y = rk_step(model, params, y, dt, euler)
    np.testing.assert_array_equal(euler_y[:2], y[:2] + dt * y[2:])
    # The two methods differ at O(dt^2) in the positions.
    assert np.max(np.abs(euler_y - rk4_y)) > 1e-7
