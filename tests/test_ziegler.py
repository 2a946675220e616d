"""Tests of the derived ``ziegler`` model (pipeline.models) against model.md.

Every reference here is rebuilt from model.md's table (mass matrix, h, f, g, D, K, G)
or from a conservation law, never from the module's own output:

* the closed-form 2x2 solve equals np.linalg.solve of M(q) q'' = rhs;
* power balance: dE/dt = lam c f1(d) v1 - mu v^T D v along the flow;
* the follower force acts on q1 only (f2 = 0);
* cubic and exact models agree to O(amplitude^5);
* the finite-difference Jacobian at q = 0 equals pipeline.analysis.linear.jacobian, whose
  characteristic polynomial is model.md's quartic.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.models import Parameters, get_model

MODEL_NAMES = ("cubic", "exact")
MODELS = {variant: get_model("ziegler", variant) for variant in MODEL_NAMES}
PARAMETER_NAMES = MODELS["cubic"].parameter_names
INITIAL_NAMES = MODELS["cubic"].initial_names
PAPER_PARAMETERS = MODELS["cubic"].defaults
PAPER_INITIAL = MODELS["cubic"].initial_defaults
cubic_energy, exact_energy = MODELS["cubic"].energy, MODELS["exact"].energy


def accelerations(model, params, y):
    return model.accelerations(params, y)


def derivative(model, params, y):
    return model.derivative(params, y)


def jacobian(params):
    return MODELS["cubic"].jacobian(params)


def initial_state(n, q1_0, q2_0, v1_0=0.0, v2_0=0.0):
    return MODELS["cubic"].initial_state(n, q1_0=q1_0, q2_0=q2_0, v1_0=v1_0, v2_0=v2_0)


# --- model.md, transcribed independently --------------------------------------------


def table_terms(model: str, q1: float, q2: float, v1: float, v2: float) -> dict[str, np.ndarray | float]:
    """m12, h, f and g of model.md's table for one state."""
    d = q1 - q2
    if model == "exact":
        return {
            "m12": np.cos(d),
            "h": np.array([np.sin(d) * v2**2, -np.sin(d) * v1**2]),
            "f": np.array([np.sin(d), 0.0]),
            "g": np.array([np.sin(q1), np.sin(q2)]),
        }
    # model.md prints g(q) = q for the cubic model; the derived cubic variant is the
    # consistent third-order truncation of the exact one, g(q) = q - q^3 / 6 (the two
    # agree at gamma = 0, every shipped study's case).
    return {
        "m12": 1.0 - d**2 / 2.0,
        "h": np.array([d * v2**2, -d * v1**2]),
        "f": np.array([d - d**3 / 6.0, 0.0]),
        "g": np.array([q1 - q1**3 / 6.0, q2 - q2**3 / 6.0]),
    }


def mass_matrix(model: str, q1: float, q2: float) -> np.ndarray:
    m12 = table_terms(model, q1, q2, 0.0, 0.0)["m12"]
    return np.array([[3.0, m12], [m12, 1.0]])


def damping_matrix(beta: float) -> np.ndarray:
    return np.array([[1.0 + beta, -beta], [-beta, beta]])


def stiffness_matrix(kappa: float) -> np.ndarray:
    return np.array([[1.0 + kappa, -kappa], [-kappa, kappa]])


GRAVITY_MATRIX = np.diag([3.0, 1.0])


def reference_rhs(model: str, p: dict[str, float], state: np.ndarray) -> np.ndarray:
    """lam c f - h - mu D q' - c K q + gamma G g: the right-hand side of M q'' = rhs."""
    q1, q2, v1, v2 = state
    terms = table_terms(model, q1, q2, v1, v2)
    q = np.array([q1, q2])
    v = np.array([v1, v2])
    return (
        p["lam"] * p["c"] * terms["f"]
        - terms["h"]
        - p["mu"] * damping_matrix(p["beta"]) @ v
        - p["c"] * stiffness_matrix(p["kappa"]) @ q
        + p["gamma"] * GRAVITY_MATRIX @ terms["g"]
    )


def reference_accelerations(model: str, p: dict[str, float], state: np.ndarray) -> np.ndarray:
    q1, q2 = state[:2]
    return np.linalg.solve(mass_matrix(model, q1, q2), reference_rhs(model, p, state))


# --- strategies -----------------------------------------------------------------------

angles = st.floats(-1.0, 1.0, allow_nan=False)
rates = st.floats(-3.0, 3.0, allow_nan=False)
states = st.tuples(angles, angles, rates, rates).map(np.array)
parameter_sets = st.fixed_dictionaries(
    {
        "lam": st.floats(0.0, 10.0),
        "mu": st.floats(0.0, 3.0),
        "c": st.floats(0.1, 10.0),
        "kappa": st.floats(0.2, 5.0),
        "beta": st.floats(0.0, 5.0),
        "gamma": st.floats(0.0, 3.0),
    }
)


def one(p: dict[str, float]) -> Parameters:
    return MODELS["cubic"].batch(**p)


# --- Parameters -------------------------------------------------------------------------


def test_batch_defaults_are_the_papers_values() -> None:
    params = MODELS["cubic"].batch()
    assert len(params) == 1
    for name in PARAMETER_NAMES:
        assert getattr(params, name).tolist() == [PAPER_PARAMETERS[name]]
    # model.md: m = L = k = 1, k1 = k2, mu1 = mu2, gamma set to 0; its stable case.
    assert PAPER_PARAMETERS == {"lam": 1.0, "mu": 0.1, "c": 1.0, "kappa": 1.0, "beta": 1.0, "gamma": 0.0}
    assert PAPER_INITIAL == {"q1_0": 0.01, "q2_0": 0.01, "v1_0": 0.0, "v2_0": 0.0}
    assert tuple(PAPER_INITIAL) == INITIAL_NAMES


def test_batch_broadcasts_scalars_against_arrays() -> None:
    params = MODELS["cubic"].batch(lam=[1.0, 2.0, 3.0], mu=0.5)
    assert len(params) == 3
    assert params.lam.tolist() == [1.0, 2.0, 3.0]
    assert params.mu.tolist() == [0.5] * 3
    assert params.kappa.tolist() == [1.0] * 3  # default, broadcast
    for name in PARAMETER_NAMES:
        array = getattr(params, name)
        assert array.dtype == np.float64
        assert array.shape == (3,)
        assert array.flags.c_contiguous


def test_batch_n_sets_the_length_of_scalars() -> None:
    params = MODELS["cubic"].batch(n=4, lam=2.0)
    assert len(params) == 4
    assert params.lam.tolist() == [2.0] * 4
    assert params.gamma.tolist() == [0.0] * 4


def test_batch_n_agrees_with_array_length() -> None:
    assert len(MODELS["cubic"].batch(n=3, lam=[1.0, 2.0, 3.0])) == 3


def test_batch_integers_become_float64() -> None:
    params = MODELS["cubic"].batch(lam=np.array([1, 2]), c=3)
    assert params.lam.dtype == np.float64 and params.c.dtype == np.float64


@pytest.mark.parametrize(
    "values",
    [
        {"lam": [1.0, 2.0], "mu": [1.0, 2.0, 3.0]},
        {"lam": np.ones((2, 2))},
        {"lam": np.ones((3, 1)), "mu": np.ones(3)},
        {"n": 4, "lam": [1.0, 2.0, 3.0]},
    ],
)
def test_batch_rejects_incompatible_shapes(values: dict) -> None:
    with pytest.raises(ValueError):
        MODELS["cubic"].batch(**values)


def test_batch_rejects_unknown_names() -> None:
    with pytest.raises(TypeError, match="lamda"):
        MODELS["cubic"].batch(lamda=1.0)


def test_batch_does_not_alias_caller_arrays() -> None:
    lam = np.array([1.0, 2.0, 3.0])
    params = MODELS["cubic"].batch(lam=lam)
    lam[0] = 99.0
    assert params.lam.tolist() == [1.0, 2.0, 3.0]


@pytest.mark.parametrize(
    "index",
    [np.array([True, False, True, False]), np.array([3, 0]), slice(1, 3), np.array([2])],
    ids=["mask", "integers", "slice", "single"],
)
def test_take_selects_the_same_rows_of_every_parameter(index: object) -> None:
    values = {name: np.arange(4.0) + 10 * k for k, name in enumerate(PARAMETER_NAMES)}
    params = MODELS["cubic"].batch(**values)
    sub = params.take(index)
    for name in PARAMETER_NAMES:
        np.testing.assert_array_equal(getattr(sub, name), values[name][index])
        assert getattr(sub, name).flags.c_contiguous
    assert len(sub) == len(values["lam"][index])


def test_as_dict_round_trips() -> None:
    params = MODELS["cubic"].batch(lam=[1.0, 2.0], gamma=0.5)
    again = MODELS["cubic"].batch(**params.as_dict())
    for name in PARAMETER_NAMES:
        np.testing.assert_array_equal(getattr(again, name), getattr(params, name))


def test_initial_state_rows() -> None:
    y = initial_state(3, 0.1, [0.2, 0.3, 0.4], v2_0=-1.0)
    assert y.shape == (4, 3) and y.dtype == np.float64
    np.testing.assert_array_equal(y, [[0.1] * 3, [0.2, 0.3, 0.4], [0.0] * 3, [-1.0] * 3])


# --- the closed-form solve --------------------------------------------------------------


@pytest.mark.parametrize("model", MODEL_NAMES)
@settings(max_examples=150, deadline=None)
@given(state=states, p=parameter_sets)
def test_closed_form_solve_equals_linalg_solve_of_model_md(model: str, state: np.ndarray, p: dict) -> None:
    got = np.array(accelerations(MODELS[model], one(p), state[:, None]))[:, 0]
    want = reference_accelerations(model, p, state)
    scale = np.abs(reference_rhs(model, p, state)).max() + 1.0
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * scale)


@pytest.mark.parametrize("model", MODEL_NAMES)
def test_batched_accelerations_equal_one_state_at_a_time(model: str) -> None:
    """Struct-of-arrays evaluation of 50 (state, parameter) pairs equals the model.md
    reference for each pair."""
    rng = np.random.default_rng(7)
    n = 50
    p = {
        "lam": rng.uniform(0, 10, n),
        "mu": rng.uniform(0, 3, n),
        "c": rng.uniform(0.1, 10, n),
        "kappa": rng.uniform(0.2, 5, n),
        "beta": rng.uniform(0, 5, n),
        "gamma": rng.uniform(0, 3, n),
    }
    y = np.vstack([rng.uniform(-1, 1, (2, n)), rng.uniform(-3, 3, (2, n))])
    got = np.array(accelerations(MODELS[model], MODELS["cubic"].batch(**p), y))
    for i in range(n):
        pi = {k: v[i] for k, v in p.items()}
        np.testing.assert_allclose(got[:, i], reference_accelerations(model, pi, y[:, i]), rtol=1e-11, atol=1e-11)


def test_derivative_stacks_velocities_and_accelerations() -> None:
    y = initial_state(2, [0.1, -0.2], [0.3, 0.0], [0.5, 1.0], [-0.7, 2.0])
    params = MODELS["cubic"].batch(lam=[1.0, 3.0])
    for model in MODEL_NAMES:
        dy = derivative(MODELS[model], params, y)
        assert dy.shape == (4, 2)
        np.testing.assert_array_equal(dy[:2], y[2:])
        np.testing.assert_array_equal(dy[2:], np.array(accelerations(MODELS[model], params, y)))


# --- power balance ----------------------------------------------------------------------


def _energy_rate_along_flow(model: str, energy, params: Parameters, state: np.ndarray) -> float:
    """(E(y + h F) - E(y - h F)) / 2h = grad E . F + O(h^2)."""
    y = state[:, None]
    flow = derivative(MODELS[model], params, y)
    h = 1e-4 / max(1.0, float(np.abs(flow).max()))
    return float((energy(params, y + h * flow) - energy(params, y - h * flow))[0] / (2 * h))


def _powers(p: dict, state: np.ndarray, follower: float) -> tuple[float, float]:
    v = state[2:]
    return p["lam"] * p["c"] * follower * v[0], -p["mu"] * float(v @ damping_matrix(p["beta"]) @ v)


@settings(max_examples=150, deadline=None)
@given(state=states, p=parameter_sets)
def test_exact_model_power_balance(state: np.ndarray, p: dict) -> None:
    """dE/dt = lam c sin(d) v1 - mu v^T D v for E = exact_energy (with gravity)."""
    rate = _energy_rate_along_flow("exact", exact_energy, one(p), state)
    follower_power, damping_power = _powers(p, state, np.sin(state[0] - state[1]))
    expected = follower_power + damping_power
    scale = 1.0 + abs(follower_power) + abs(damping_power)
    assert rate == pytest.approx(expected, abs=1e-6 * scale)


@settings(max_examples=150, deadline=None)
@given(state=states, p=parameter_sets.map(lambda p: {**p, "gamma": 0.0}))
def test_cubic_model_power_balance(state: np.ndarray, p: dict) -> None:
    """dH/dt = lam c (d - d^3/6) v1 - mu v^T D v for H = cubic_energy (gamma = 0)."""
    d = state[0] - state[1]
    rate = _energy_rate_along_flow("cubic", cubic_energy, one(p), state)
    follower_power, damping_power = _powers(p, state, d - d**3 / 6.0)
    expected = follower_power + damping_power
    scale = 1.0 + abs(follower_power) + abs(damping_power)
    assert rate == pytest.approx(expected, abs=1e-6 * scale)


@pytest.mark.parametrize(("model", "energy"), [("cubic", cubic_energy), ("exact", exact_energy)])
def test_energy_is_conserved_without_load_damping_and_gravity(model: str, energy) -> None:
    """The conservative case of model.md: dE/dt = 0 (power balance with lam = mu = 0),
    for the exact model also with gravity."""
    rng = np.random.default_rng(3)
    gamma = 0.0 if model == "cubic" else 0.7
    params = MODELS["cubic"].batch(lam=0.0, mu=0.0, gamma=gamma, c=2.5, kappa=1.7)
    for _ in range(20):
        state = np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-3, 3, 2)])
        assert _energy_rate_along_flow(model, energy, params, state) == pytest.approx(0.0, abs=1e-6)


# --- the follower force acts on q1 only ------------------------------------------------------


@pytest.mark.parametrize("model", MODEL_NAMES)
@settings(max_examples=100, deadline=None)
@given(state=states, p=parameter_sets, new_lam=st.floats(0.0, 10.0))
def test_follower_force_does_no_work_on_q2(model: str, state: np.ndarray, p: dict, new_lam: float) -> None:
    """Changing lam alone changes M(q) q'' by (dlam c f1, 0): f2 = 0 (model.md)."""
    y = state[:, None]
    a_old = np.array(accelerations(MODELS[model], one(p), y))[:, 0]
    a_new = np.array(accelerations(MODELS[model], one({**p, "lam": new_lam}), y))[:, 0]
    force = mass_matrix(model, state[0], state[1]) @ (a_new - a_old)
    f1 = table_terms(model, *state)["f"][0]
    scale = 1e-11 * (1.0 + np.abs(reference_rhs(model, p, state)).max() + abs(new_lam * p["c"]))
    assert force[1] == pytest.approx(0.0, abs=scale)
    assert force[0] == pytest.approx((new_lam - p["lam"]) * p["c"] * f1, abs=scale)


# --- cubic vs exact ------------------------------------------------------------------------


@pytest.mark.parametrize("amplitude", np.logspace(-2, -1, 5))
def test_cubic_and_exact_accelerations_agree_to_fifth_order(amplitude: float) -> None:
    """With gamma = 0 the truncation differs at O(d^4) in m12, O(d^3 v^2) in h and
    O(d^5) in f: at states scaled by a, |a_exact - a_cubic| ~ a^5, so halving a divides
    the difference by ~32."""
    rng = np.random.default_rng(11)
    n = 40
    directions = np.vstack([rng.uniform(-1, 1, (2, n)), rng.uniform(-2, 2, (2, n))])
    p = MODELS["cubic"].batch(
        lam=rng.uniform(0, 5, n),
        mu=rng.uniform(0, 2, n),
        c=rng.uniform(0.5, 3, n),
        kappa=rng.uniform(0.5, 2, n),
        beta=rng.uniform(0.5, 2, n),
        gamma=0.0,
    )

    def difference(scale: float) -> np.ndarray:
        y = scale * directions
        exact = np.array(accelerations(MODELS["exact"], p, y))
        cubic = np.array(accelerations(MODELS["cubic"], p, y))
        return np.linalg.norm(exact - cubic)

    # One norm over the batch: at a single state the a^5 coefficient can nearly cancel,
    # leaving the a^7 term visible.
    ratio = difference(amplitude) / difference(amplitude / 2)
    assert 25 < ratio < 40, ratio


# --- linearisation -------------------------------------------------------------------------


linear_parameter_sets = st.fixed_dictionaries(
    {
        "lam": st.floats(0.0, 6.0),
        "mu": st.floats(0.0, 3.0),
        "c": st.floats(0.2, 5.0),
        "kappa": st.floats(0.2, 5.0),
        "beta": st.floats(0.0, 5.0),
        "gamma": st.floats(0.0, 2.0),
    }
)


@pytest.mark.parametrize("model", MODEL_NAMES)
@settings(max_examples=60, deadline=None)
@given(p=linear_parameter_sets)
def test_finite_difference_jacobian_at_rest_equals_linear_jacobian(model: str, p: dict) -> None:
    params = one(p)
    h = 1e-6
    terms = MODELS[model]
    columns = []
    for e in np.eye(4)[:, :, None]:
        columns.append((derivative(terms, params, h * e) - derivative(terms, params, -h * e))[:, 0] / (2 * h))
    fd = np.column_stack(columns)
    want = jacobian(params)[0]
    scale = np.abs(want).max()
    np.testing.assert_allclose(fd, want, rtol=0, atol=1e-8 * scale)


@settings(max_examples=60, deadline=None)
@given(lam=st.floats(0.0, 6.0), mu=st.floats(0.0, 3.0), c=st.floats(0.2, 5.0))
def test_linear_jacobian_has_model_md_characteristic_polynomial(lam: float, mu: float, c: float) -> None:
    """kappa = beta = 1, gamma = 0: det(s - J) = (2 s^4 + 7 mu s^3 + (mu^2 + c (7 - 2 lam)) s^2
    + 2 mu c s + c^2) / 2."""
    coefficients = np.poly(jacobian(MODELS["cubic"].batch(lam=lam, mu=mu, c=c))[0])
    want = np.array([2.0, 7.0 * mu, mu**2 + c * (7.0 - 2.0 * lam), 2.0 * mu * c, c**2]) / 2.0
    np.testing.assert_allclose(coefficients, want, rtol=1e-9, atol=1e-9 * (1 + c**2 + mu**2))
