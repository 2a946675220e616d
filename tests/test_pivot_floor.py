"""The dense mass solve's pivot floor is relative to the pivots of M0 = M(0), not to
M's diagonal: a heavy tip makes M nearly rank one at every state (relative pivots
about 1 / (2 N tip_mass)), a valid state that the old floor (1e-6 x the diagonal)
turned into NaN, a false escape at t = 0, from tip_mass ~1e5-1e6."""

from __future__ import annotations

import mpmath
import numpy as np
import pytest
import sympy

from pipeline.engines.registry import get_engine, resolve_engine
from pipeline.engines.request import ObservationRequest
from pipeline.engines.schedule import Schedule
from pipeline.models import get_model
from pipeline.models.codegen import MASS_PIVOT_FLOOR
from pipeline.models.runtime import rest_pivot_floors, solve_batch

#: Dense-solve models (the structured solve starts at N = 5 for the exact chain).
DENSE = [("chain", "exact", 2), ("chain", "exact", 4), ("chain", "cubic", 3)]
HEAVY = {"tip_mass": 1e6, "tip_inertia": 1e3, "kappa": 1.3, "beta": 0.7, "gamma": 0.4, "eta": 0.05}


def _reference(model, values: dict[str, float], q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """q'' from the derived M(q) and F(q, v), solved at 40 digits (mpmath)."""
    eq = model.equations
    lagrangian = eq.lagrangian
    point = {symbol: sympy.Float(values[name], 40) for name, symbol in lagrangian.parameters.items()}
    point |= {s: sympy.Float(float(x), 40) for s, x in zip(lagrangian.coordinates, q, strict=True)}
    point |= {s: sympy.Float(float(x), 40) for s, x in zip(lagrangian.velocities, v, strict=True)}
    with mpmath.workdps(40):
        mass = mpmath.matrix([[mpmath.mpf(str(e.xreplace(point).evalf(40))) for e in row] for row in eq.mass.tolist()])
        forcing = mpmath.matrix([mpmath.mpf(str(f.xreplace(point).evalf(40))) for f in eq.forcing])
        return np.array([float(x) for x in mpmath.lu_solve(mass, forcing)])


@pytest.mark.parametrize("key", DENSE, ids=lambda k: f"{k[0]}{k[2]}-{k[1]}")
def test_a_heavy_tip_is_solved_not_refused(key):
    """Accelerations with tip_mass 1e6 at rest and at moderate angles: finite, and
    within cond(M) x eps (x a margin for the forcing's own rounding) of a 40-digit
    solve of the derived equations."""
    model = get_model(*key)
    n = model.n_dof
    values = {**{spec.name: spec.default for spec in model.parameters}, **HEAVY}
    rng = np.random.default_rng(7)
    for q, v in [(np.zeros(n), np.zeros(n)), (rng.uniform(-0.5, 0.5, n), rng.uniform(-1, 1, n))]:
        y = np.concatenate([q, v])[:, None]
        got = model.accelerations(model.batch(1, **values), y)[:, 0]
        assert np.isfinite(got).all()
        expected = _reference(model, values, q, v)
        scale = max(np.abs(expected).max(), 1e-300)
        mass = np.array(model.equations.mass.subs(
            {**dict(zip(model.equations.lagrangian.coordinates, q, strict=True)),
             **{s: values[k] for k, s in model.equations.lagrangian.parameters.items()}}
        ), dtype=float)  # fmt: skip
        bound = 1e3 * np.linalg.cond(mass) * np.finfo(float).eps
        assert np.abs(got - expected).max() <= bound * scale, (key, q)


def test_the_floors_are_the_rest_pivots_scaled_and_nan_for_an_indefinite_rest_matrix():
    """rest_pivot_floors: MASS_PIVOT_FLOOR x the LDL^T pivots of M0 (here a 3 x 3 with
    pivots 4, 2, 1 by construction); an M0 that is not positive definite gets NaN
    floors, so every solve of that run is NaN."""
    lower = np.array([[1.0, 0.0, 0.0], [0.5, 1.0, 0.0], [-0.25, 0.75, 1.0]])
    rest = lower @ np.diag([4.0, 2.0, 1.0]) @ lower.T
    upper = [rest[i, j] for i in range(3) for j in range(i, 3)]
    floors = rest_pivot_floors(upper, 3, MASS_PIVOT_FLOOR)
    np.testing.assert_allclose([float(f) for f in floors], MASS_PIVOT_FLOOR * np.array([4.0, 2.0, 1.0]), rtol=1e-12)
    indefinite = upper.copy()
    indefinite[0] = -1.0
    assert np.isnan(rest_pivot_floors(indefinite, 3, MASS_PIVOT_FLOOR)).all()
    solution = solve_batch(upper, [np.ones(1)] * 3, 3, (1,), rest_pivot_floors(indefinite, 3, MASS_PIVOT_FLOOR))
    assert np.isnan(solution).all()
    assert np.isfinite(solve_batch(upper, [np.ones(1)] * 3, 3, (1,), floors)).all()


@pytest.mark.skipif(resolve_engine("auto") != "numba", reason="numba is not installed")
@pytest.mark.slow  # compiles a numba kernel of its own (5-12 s cold)
def test_numba_and_numpy_agree_on_a_heavy_tip_dense_chain():
    """The compiled kernel's floors (printed LDL^T of M0 per run) decide as the numpy
    engine's (Cholesky of M0): no run escapes, states agree to 1e-9."""
    model = get_model("chain", "cubic", 3)
    params = model.batch(4, lam=np.linspace(0.5, 2.0, 4), mu=0.3, tip_mass=np.array([0.0, 1e4, 1e5, 1e6]))
    y0 = model.initial_state(4)
    schedule = Schedule.from_step(2.0, 0.005).for_batch(4)
    request = ObservationRequest(4, 0.1, 0.5, 10.0)
    numpy_run = get_engine("numpy")(model, params, y0, schedule, request)
    numba_run = get_engine("numba")(model, params, y0, schedule, request)
    for run in (numpy_run, numba_run):
        assert not np.isfinite(run["escape_time"]).any()
    np.testing.assert_allclose(numba_run["y"], numpy_run["y"], rtol=1e-9, atol=1e-12)


def test_a_parameter_free_rest_matrix_prints_its_floors_as_numbers():
    """ziegler's M0 holds no parameter: its floor is the number MASS_PIVOT_FLOOR x det M0
    in the code (no per-run constant); the chain's depends on the tip and is one."""
    ziegler = get_model("ziegler", "cubic")
    rest = np.array(ziegler.equations.mass.subs({q: 0 for q in ziegler.equations.lagrangian.coordinates}), dtype=float)
    source = ziegler.numba_source()[0]
    floor = MASS_PIVOT_FLOOR * np.linalg.det(rest)
    (line,) = [line for line in source.splitlines() if "valid = (det > " in line]
    assert "pf0" not in source
    assert float(line.split("valid = (det > ")[1].split(")")[0]) == pytest.approx(floor, rel=1e-12)
    chain_source = get_model("chain", "exact", 2).numba_source()[0]
    assert "valid = (det > pf0)" in chain_source


def _two_dof_model(name: str, kinetic_of) -> object:
    """A user model of two coordinates with kinetic energy ``kinetic_of(q, v, p)``."""
    from pathlib import Path

    from pipeline.models.model import Definition, Model
    from pipeline.models.spec import Lagrangian, ParameterSpec, coordinate_symbols, parameter_symbols

    specs = (ParameterSpec("a", "a", "", 1.0, "inertia", lower=-1e6, upper=1e6),)

    def lagrangian(n: int) -> Lagrangian:
        q, v = coordinate_symbols(n)
        p = parameter_symbols(specs)
        potential = q[1] ** 2 / 2  # no force on q1: a valid state at rest stays at rest
        dissipation = (v[0] ** 2 + v[1] ** 2) / 20
        return Lagrangian(tuple(q), tuple(v), p, kinetic_of(q, v, p), potential, dissipation, (0, 0))

    definition = Definition(name=name, description=name, parameters=specs, lagrangian=lagrangian,
                            initial=lambda n: {"q1_0": 0.01, "q2_0": 0.0, "v1_0": 0.0, "v2_0": 0.0},
                            n_links_range=(2, 2), default_n_links=2, source=Path(__file__))  # fmt: skip
    return Model(definition, "exact", 2)


def _both_engines(model, params, y):
    """Accelerations of the numpy kernel and the first RK4 slope of the numba engine's
    run (its escape time: finite where the solve gave NaN)."""
    request = ObservationRequest(4, 0.1, 0.5, 10.0)
    schedule = Schedule.from_step(0.02, 0.01).for_batch(len(params))
    engines = ["numpy"] + (["numba"] if resolve_engine("auto") == "numba" else [])
    return model.accelerations(params, y), [get_engine(e)(model, params, y, schedule, request) for e in engines]


@pytest.mark.slow  # compiles a numba kernel of its own (5-12 s cold)
def test_a_model_that_loses_inertia_away_from_rest_is_not_refused():
    """T = 1/2 (a + cos^2 q1) q1'^2 + 1/2 q2'^2 with a = 1e-7: M is positive definite at
    every state, its first pivot 1e7 below its rest value at q1 = pi/2; that pivot is
    still far above 1e-6 of its own diagonal entry, so the state is solved (at rest,
    with no force on q1, the run stays there: no escape)."""
    model = _two_dof_model("losing", lambda q, v, p: (p["a"] + sympy.cos(q[0]) ** 2) * v[0] ** 2 / 2 + v[1] ** 2 / 2)
    params = model.batch(2, a=np.array([1e-7, 1.0]))
    y = np.array([[np.pi / 2 - 1e-4] * 2, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    accelerations, runs = _both_engines(model, params, y)
    assert np.isfinite(accelerations).all() and np.all(accelerations[0] == 0.0)
    np.testing.assert_allclose(accelerations[1], -y[1], rtol=1e-12)
    for run in runs:
        assert not np.isfinite(run["escape_time"]).any()


@pytest.mark.slow  # compiles a numba kernel of its own (5-12 s cold)
def test_a_rest_mass_matrix_that_is_not_positive_definite_gives_nan():
    """a < 0 makes M0 = diag(a + 1, 1) + coupling indefinite: every solve of that run
    is NaN (an escape at the first step), never a number; a > 0 solves."""
    model = _two_dof_model(
        "indefinite", lambda q, v, p: (p["a"] + 1) * v[0] ** 2 / 2 + v[0] * v[1] + v[1] ** 2 / 2
    )  # M0 = [[a + 1, 1], [1, 1]]: det M0 = a
    params = model.batch(2, a=np.array([-0.5, 0.5]))
    y = np.array([[0.1, 0.1], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    accelerations, runs = _both_engines(model, params, y)
    assert np.isnan(accelerations[:, 0]).all() and np.isfinite(accelerations[:, 1]).all()
    for run in runs:
        assert np.isfinite(run["escape_time"][0]) and not np.isfinite(run["escape_time"][1])
