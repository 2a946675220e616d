"""Tests of pipeline.analysis.hopf: the Hopf bifurcation of q = 0 at the damped flutter load.

References independent of the code under test: model.md's closed forms for
kappa = beta = 1 (lam_cr = 41/28 + mu^2 / (2 c) and the characteristic polynomial),
finite differences of the model functions and of the spectral abscissa, eigenvalue
perturbation theory, and direct simulation with ``pipeline.study.simulate.run_batch``.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pipeline.classification.classify import Thresholds
from pipeline.study.config import SolverConfig
from pipeline.analysis.hopf import (
    TAYLOR,
    HopfPoint,
    critical_eigenvectors,
    derivative_forms,
    hopf_point,
)
from pipeline.analysis.linear import jacobian, spectral_abscissa
from pipeline.models.legacy import MODELS, Parameters, initial_state
from pipeline.study.simulate import run_batch

RNG_SEED = 20240611
#: Points (mu, kappa, beta) for the analytic-vs-numeric comparison of l1.
POINTS = [
    (0.1, 1.0, 1.0),
    (0.5, 1.0, 1.0),
    (2.0, 1.0, 1.0),
    (0.5, 0.3, 2.0),
    (1.0, 3.0, 0.5),
    (0.3, 1.0, 0.1),
]
#: The mu values of the report table.
TABLE_MU = (0.1, 0.5, 1.0, 2.0)
#: Simulations use the reference engine, so they test the prediction and not an engine.
ENGINE = "numpy"


def _random_complex(rng: np.random.Generator) -> np.ndarray:
    return rng.normal(size=4) + 1j * rng.normal(size=4)


# ------------------------------------------------------------------ derivative forms


@pytest.mark.parametrize("model", sorted(MODELS))
def test_taylor_table_matches_model_functions(model):
    """The hand-written derivatives at 0 agree with finite differences of the very
    functions in pipeline.models.legacy.MODELS (orders 0..3)."""
    terms, table = MODELS[model], TAYLOR[model]
    h = 1e-2
    x = h * np.arange(-3, 4, dtype=np.float64)
    for name in ("coupling", "gyroscopic", "follower", "gravity"):
        values = getattr(terms, name)(x)
        # Degree-6 fit on 7 points: the Taylor coefficients up to order 3 to O(h^4).
        coefficients = np.polynomial.polynomial.polyfit(x, values, 6)[:4]
        derivatives = coefficients * np.array([1.0, 1.0, 2.0, 6.0])
        np.testing.assert_allclose(derivatives, getattr(table, name), atol=1e-6, err_msg=name)


@pytest.mark.parametrize("model", sorted(MODELS))
@pytest.mark.parametrize("method", ["analytic", "numeric"])
def test_jacobian_matches_linear_module(model, method):
    lam, mu, c, kappa, beta, gamma = 1.7, 0.4, 2.0, 0.7, 1.5, 0.1
    a, _, _ = derivative_forms(model, lam, mu, c, kappa, beta, gamma, method)
    reference = jacobian(Parameters.batch(lam=lam, mu=mu, c=c, kappa=kappa, beta=beta, gamma=gamma))[0]
    np.testing.assert_allclose(a, reference, atol=1e-9)


@pytest.mark.parametrize("model", sorted(MODELS))
@pytest.mark.parametrize("gamma", [0.0, 0.1])
def test_forms_analytic_vs_numeric(model, gamma):
    """B vanishes (both models are odd in y) and C agrees between the hand
    derivation and finite differences, on random complex vectors."""
    rng = np.random.default_rng(RNG_SEED)
    args = dict(model=model, lam=1.6, mu=0.5, c=1.5, kappa=0.8, beta=1.3, gamma=gamma)
    _, b_an, c_an = derivative_forms(**args, method="analytic")
    _, b_fd, c_fd = derivative_forms(**args, method="numeric")
    for _ in range(5):
        x, y, z = (_random_complex(rng) for _ in range(3))
        assert np.all(b_an(x, y) == 0)
        np.testing.assert_allclose(b_fd(x, y), 0.0, atol=1e-7)
        expected = c_an(x, y, z)
        assert np.abs(expected).max() > 1e-2  # the test is not vacuous
        np.testing.assert_allclose(c_fd(x, y, z), expected, rtol=0, atol=1e-7 * np.abs(expected).max())
        # Symmetry of the trilinear form.
        np.testing.assert_allclose(c_an(y, z, x), expected, atol=1e-12)


# ------------------------------------------------------------------ l1


@pytest.mark.parametrize("model", sorted(MODELS))
@pytest.mark.parametrize(("mu", "kappa", "beta"), POINTS)
def test_l1_analytic_vs_numeric(model, mu, kappa, beta):
    analytic = hopf_point(mu, kappa=kappa, beta=beta, model=model, method="analytic")
    numeric = hopf_point(mu, kappa=kappa, beta=beta, model=model, method="numeric")
    assert numeric.l1 == pytest.approx(analytic.l1, rel=1e-6)
    assert numeric.omega == pytest.approx(analytic.omega, rel=1e-9)
    assert numeric.type == analytic.type


@pytest.mark.parametrize(("mu", "kappa", "beta"), POINTS)
@pytest.mark.parametrize("method", ["analytic", "numeric"])
def test_cubic_and_exact_share_l1_without_gravity(mu, kappa, beta, method):
    cubic = hopf_point(mu, kappa=kappa, beta=beta, model="cubic", method=method)
    exact = hopf_point(mu, kappa=kappa, beta=beta, model="exact", method=method)
    assert exact.l1 == pytest.approx(cubic.l1, rel=1e-12 if method == "analytic" else 1e-6)
    assert exact.amplitude_q1_coeff == pytest.approx(cubic.amplitude_q1_coeff, rel=1e-6)


def test_gravity_separates_the_models():
    """sin q against q: at gamma != 0 the cubic term of gravity differs, and so does l1."""
    cubic = hopf_point(0.5, gamma=0.1, model="cubic")
    exact = hopf_point(0.5, gamma=0.1, model="exact")
    assert cubic.lam_cr == exact.lam_cr
    assert abs(exact.l1 - cubic.l1) > 1e-3
    assert hopf_point(0.5, gamma=0.1, model="exact", method="numeric").l1 == pytest.approx(exact.l1, rel=1e-6)


def test_supercritical_over_the_paper_range():
    """Scan mu in [0.05, 3] (kappa = beta = 1): l1 < 0 throughout, so the boundary is
    a supercritical Hopf bifurcation (no subcritical branch to test)."""
    for mu in np.linspace(0.05, 3.0, 16):
        point = hopf_point(float(mu))
        assert point.type == "supercritical"
        assert point.l1 < 0


def test_report_table_is_consistent():
    """The l1 table of the report: both models and methods agree at every mu."""
    for mu in TABLE_MU:
        variants = [(m, k) for m in ("cubic", "exact") for k in ("analytic", "numeric")]
        values = [hopf_point(mu, model=m, method=k).l1 for m, k in variants]
        np.testing.assert_allclose(values, values[0], rtol=1e-6)


def test_time_scale_invariance():
    """With mu / sqrt(c) fixed, lam_cr, omega / sqrt(c), slope / sqrt(c), the type and
    the amplitude coefficients do not depend on c (l1's magnitude does, via <q, q> = 1
    on a state mixing rad and rad/s)."""
    base = hopf_point(0.5, c=1.0)
    for c in (0.25, 9.0):
        scaled = hopf_point(0.5 * math.sqrt(c), c=c)
        assert scaled.lam_cr == pytest.approx(base.lam_cr, rel=1e-12)
        assert scaled.omega / math.sqrt(c) == pytest.approx(base.omega, rel=1e-10)
        assert scaled.growth_rate_slope / math.sqrt(c) == pytest.approx(base.growth_rate_slope, rel=1e-7)
        assert scaled.type == base.type
        assert scaled.amplitude_q1_coeff == pytest.approx(base.amplitude_q1_coeff, rel=1e-7)
        assert scaled.amplitude_q2_coeff == pytest.approx(base.amplitude_q2_coeff, rel=1e-7)


# ------------------------------------------------------------------ linear data


@pytest.mark.parametrize("c", [1.0, 4.0])
@pytest.mark.parametrize("mu", [0.05, 0.5, 1.0, 2.0])
def test_lam_cr_and_omega_against_closed_form(mu, c):
    point = hopf_point(mu, c=c)
    assert point.lam_cr == pytest.approx(41.0 / 28.0 + mu * mu / (2.0 * c), rel=1e-12)
    s = 1j * point.omega
    lam = point.lam_cr
    polynomial = 2 * s**4 + 7 * mu * s**3 + (mu**2 + c * (7 - 2 * lam)) * s**2 + 2 * mu * c * s + c**2
    assert abs(polynomial) <= 1e-10 * c**2
    # Imaginary part -7 mu w^3 + 2 mu c w = 0 gives w^2 = 2 c / 7.
    assert point.omega**2 == pytest.approx(2.0 * c / 7.0, rel=1e-12)


@pytest.mark.parametrize(("mu", "kappa", "beta"), POINTS)
def test_growth_rate_slope(mu, kappa, beta):
    point = hopf_point(mu, kappa=kappa, beta=beta)
    h = 1e-5
    lam = point.lam_cr + np.array([-h, h])
    abscissa = spectral_abscissa(Parameters.batch(lam=lam, mu=mu, kappa=kappa, beta=beta))
    assert point.growth_rate_slope == pytest.approx((abscissa[1] - abscissa[0]) / (2 * h), rel=1e-6)
    # Eigenvalue perturbation: ds/dlam = <p, (dA/dlam) q> / <p, q>, A linear in lam.
    a0, a1 = jacobian(Parameters.batch(lam=np.array([0.0, 1.0]), mu=mu, kappa=kappa, beta=beta))
    critical = jacobian(Parameters.batch(lam=point.lam_cr, mu=mu, kappa=kappa, beta=beta))[0]
    _, q, p = critical_eigenvectors(critical)
    assert point.growth_rate_slope == pytest.approx(np.vdot(p, (a1 - a0) @ q).real, rel=1e-8)
    assert point.growth_rate_slope > 0


def test_eigenvector_normalisation():
    a = jacobian(Parameters.batch(lam=hopf_point(0.7).lam_cr, mu=0.7))[0]
    s, q, p = critical_eigenvectors(a)
    assert abs(s.real) < 1e-12 and s.imag > 0
    np.testing.assert_allclose(a @ q, s * q, atol=1e-12)
    np.testing.assert_allclose(a.T @ p, np.conj(s) * p, atol=1e-12)
    assert np.vdot(q, q) == pytest.approx(1.0)
    assert np.vdot(p, q) == pytest.approx(1.0)


# ------------------------------------------------------------------ API


@pytest.mark.parametrize("mu", [0.0, -0.1, float("nan")])
def test_no_hopf_point_without_damping(mu):
    with pytest.raises(ValueError, match="Krein"):
        hopf_point(mu)


def test_no_flutter_load():
    with pytest.raises(ValueError, match="no flutter load"):
        hopf_point(0.5, gamma=0.3)  # gravity beyond the springs: unstable at lam = 0
    with pytest.raises(ValueError, match="no flutter load"):
        hopf_point(20.0)  # lam_cr = 41/28 + 200 lies beyond the searched range


def test_bad_model_and_method():
    with pytest.raises(ValueError, match="model"):
        hopf_point(0.5, model="quintic")
    with pytest.raises(ValueError, match="method"):
        hopf_point(0.5, method="symbolic")


def test_to_dict_and_predicted_amplitude():
    point = hopf_point(0.5)
    data = point.to_dict()
    keys = ("lam_cr", "omega", "l1", "type", "amplitude_q1_coeff", "amplitude_q2_coeff", "growth_rate_slope")
    assert set(keys) <= set(data)
    assert json.loads(json.dumps(data, allow_nan=False)) == data
    lam = point.lam_cr + np.array([-0.1, 0.0, 0.01, 0.04])
    q1, q2 = point.predicted_amplitude(lam)
    assert q1[0] == q1[1] == q2[0] == q2[1] == 0.0
    assert q1[3] == pytest.approx(2.0 * q1[2])
    assert q2[2] == pytest.approx(point.amplitude_q2_coeff * 0.1)
    subcritical = HopfPoint(
        **{
            **data,
            "l1": 0.1,
            "type": "subcritical",
            "amplitude_q1_coeff": math.nan,
            "amplitude_q2_coeff": math.nan,
        }
    )
    q1, q2 = subcritical.predicted_amplitude(lam)
    assert np.isnan(q1).all() and np.isnan(q2).all()
    assert subcritical.to_dict()["amplitude_q1_coeff"] is None
    json.dumps(subcritical.to_dict(), allow_nan=False)


# ------------------------------------------------------------------ simulation


def test_amplitude_from_the_predicted_cycle():
    """Started on the predicted cycle 2 Re(z q), the simulated orbit stays within 2 %
    of the prediction, and the relative error shrinks as lam -> lam_cr."""
    mu = 0.5
    point = hopf_point(mu)
    assert point.type == "supercritical"
    _, q, _ = critical_eigenvectors(jacobian(Parameters.batch(lam=point.lam_cr, mu=mu))[0])
    offsets = np.array([0.01, 0.02, 0.04])
    radius = point.amplitude_q1_coeff * np.sqrt(offsets) / (2.0 * abs(q[0]))
    y0 = np.ascontiguousarray(2.0 * np.real(np.outer(q, radius)))
    lam = point.lam_cr + offsets
    solver = SolverConfig(model="cubic", t_end=1000.0, t_max=1000.0, dt=None, engine=ENGINE)
    out = run_batch(Parameters.batch(lam=lam, mu=mu), y0, solver, Thresholds())
    predicted = point.predicted_amplitude(lam)
    for name, expected in zip(("amplitude_q1", "amplitude_q2"), predicted, strict=True):
        error = np.abs(out[name] / expected - 1.0)
        assert error.max() < 0.02, (name, error)
        assert error[0] < error[1] < error[2], (name, error)


@pytest.mark.slow
def test_amplitude_from_a_small_disturbance():
    """The paper's initial state 0.01 rad grows onto the cycle; its amplitude matches
    the prediction within 5 % and scales like sqrt(lam - lam_cr)."""
    mu = 0.5
    point = hopf_point(mu)
    assert point.type == "supercritical"
    lam = point.lam_cr + np.array([0.01, 0.02])
    solver = SolverConfig(model="cubic", t_end=8000.0, t_max=8000.0, dt=None, engine=ENGINE)
    out = run_batch(Parameters.batch(lam=lam, mu=mu), initial_state(2, 0.01, 0.01), solver, Thresholds())
    predicted = point.predicted_amplitude(lam)
    for name, expected in zip(("amplitude_q1", "amplitude_q2"), predicted, strict=True):
        np.testing.assert_allclose(out[name], expected, rtol=0.05, err_msg=name)
        assert out[name][1] / out[name][0] == pytest.approx(math.sqrt(2.0), rel=0.03)
    assert out["growth_rate"][1] < 1e-3 * point.growth_rate_slope  # settled: flat envelope


def test_no_initial_state_dependence_below_the_boundary():
    """Supercritical, so no unstable cycle surrounds q = 0 below lam_cr: small and
    large disturbances (0.01 and 1 rad) both decay, the large one by a larger factor
    (the cubic terms add damping)."""
    mu = 0.5
    point = hopf_point(mu)
    amplitudes = np.array([0.01, 1.0])
    params = Parameters.batch(lam=point.lam_cr - 0.2, mu=mu, n=2)
    solver = SolverConfig(model="cubic", t_end=600.0, t_max=600.0, dt=None, engine=ENGINE)
    out = run_batch(params, initial_state(2, amplitudes, amplitudes), solver, Thresholds())
    assert list(out["label"]) == ["stable", "stable"]
    ratio = out["amplitude_q1"] / amplitudes
    assert ratio[1] < ratio[0] < 1.0


def test_sweep_labels_follow_the_supercritical_type():
    """l1 < 0 at mu = 0.5: no limit cycle below lam_cr whatever the initial angle
    (a subcritical Hopf point would show large cycles there for large q1(0)), and a
    limit cycle above it."""
    from pipeline.study.config import config_from_dict
    from pipeline.study.grid import batch_inputs, grid_values
    from pipeline.study.simulate import run_batch

    point = hopf_point(0.5)
    assert point.type == "supercritical" and point.l1 < 0
    config = config_from_dict(
        {
            "grid": {
                "lam": {"values": [point.lam_cr - 0.3, point.lam_cr - 0.1, point.lam_cr + 0.3]},
                "q1_0": {"values": [0.01, 0.3, 1.0]},
            },
            "parameters": {"mu": 0.5},
            "initial": {"q2_0": 0.0},
            "solver": {"t_end": 400, "engine": "numpy"},
        }
    )
    params, y0 = batch_inputs(grid_values(config))
    labels = run_batch(params, y0, config.solver, config.classifier)["label"].reshape(3, 3)
    assert (labels[:2] == "stable").all()
    assert (labels[2] == "limit_cycle").all()
