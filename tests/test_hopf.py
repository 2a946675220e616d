"""Tests of pipeline.analysis.hopf: the Hopf bifurcation of q = 0 at the damped flutter load.

References independent of the code under test: the two-bar column's derivative
forms worked out by hand (``TAYLOR`` and ``hand_forms`` below, kept here as the
independent reference for the generated ones), model.md's closed forms for
kappa = beta = 1 (lam_cr = 41/28 + mu^2 / (2 c) and the characteristic polynomial),
finite differences of the model's vector field and of the spectral abscissa,
eigenvalue perturbation theory, and direct simulation.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
import pytest

from pipeline.analysis.hopf import HopfPoint, critical_eigenvectors, derivative_forms, hopf_point
from pipeline.analysis.linear import spectral_abscissa
from pipeline.models import get_model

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
VARIANTS = ("cubic", "exact")


def ziegler(variant: str = "cubic"):
    return get_model("ziegler", variant)


def _random_complex(rng: np.random.Generator, size: int = 4) -> np.ndarray:
    return rng.normal(size=size) + 1j * rng.normal(size=size)


# ------------------------------------------------------------------ the hand-derived reference


@dataclass(frozen=True)
class TaylorCoefficients:
    """Derivatives of order 0..3 at 0 of the two-bar column's functions of model.md:
    coupling m12(d), gyroscopic s(d) (h = (s(d) v2^2, -s(d) v1^2)), follower f(d),
    gravity g(x), worked out by hand."""

    coupling: tuple[float, float, float, float]
    gyroscopic: tuple[float, float, float, float]
    follower: tuple[float, float, float, float]
    gravity: tuple[float, float, float, float]


#: exact: cos, sin, sin, sin; cubic: the third-order truncation of the equations,
#: 1 - d^2/2, d, d - d^3/6 and (gravity truncated like everything else) x - x^3/6.
_SINE = (0.0, 1.0, 0.0, -1.0)
_COSINE = (1.0, 0.0, -1.0, 0.0)
TAYLOR: dict[str, TaylorCoefficients] = {
    "exact": TaylorCoefficients(coupling=_COSINE, gyroscopic=_SINE, follower=_SINE, gravity=_SINE),
    "cubic": TaylorCoefficients(coupling=_COSINE, gyroscopic=(0.0, 1.0, 0.0, 0.0), follower=_SINE, gravity=_SINE),
}


def hand_forms(variant: str, lam: float, mu: float, c: float, kappa: float, beta: float, gamma: float):
    """A (4, 4), B, C of the two-bar field at 0 from the Leibniz rule on W = M^-1 and
    r (the right-hand side), as in the original hand derivation:

        D a[x]       = W0 Dr[x]
        D2 a[x,y]    = DW[x] Dr[y] + DW[y] Dr[x] + W0 D2r[x,y]
        D3 a[x,y,z]  = sum_3 D2W[x,y] Dr[z] + sum_3 DW[x] D2r[y,z] + W0 D3r[x,y,z]

    with DW[x] = W' d_x, W' = -W0 M' W0, W'' = 2 W0 M' W0 M' W0 - W0 M'' W0."""
    t = TAYLOR[variant]
    m0, m1, m2, _ = t.coupling
    s0, s1, _, _ = t.gyroscopic
    _, f1, f2, f3 = t.follower
    _, g1, g2, g3 = t.gravity
    swap = np.array([[0.0, 1.0], [1.0, 0.0]])
    w0 = np.linalg.inv(np.array([[3.0, m0], [m0, 1.0]]))
    w1 = -m1 * w0 @ swap @ w0
    w2 = 2.0 * m1 * m1 * w0 @ swap @ w0 @ swap @ w0 - m2 * w0 @ swap @ w0

    def parts(x):
        q1, q2, v1, v2 = x
        return q1, q2, v1, v2, q1 - q2

    def dr(x):
        q1, q2, v1, v2, d = parts(x)
        return np.array([
            lam * c * f1 * d - mu * ((1.0 + beta) * v1 - beta * v2) - c * (q1 + kappa * d) + 3.0 * gamma * g1 * q1,
            mu * beta * (v1 - v2) + c * kappa * d + gamma * g1 * q2,
        ])  # fmt: skip

    def d2r(x, y):
        xq1, xq2, xv1, xv2, xd = parts(x)
        yq1, yq2, yv1, yv2, yd = parts(y)
        return np.array([
            lam * c * f2 * xd * yd - 2.0 * s0 * xv2 * yv2 + 3.0 * gamma * g2 * xq1 * yq1,
            2.0 * s0 * xv1 * yv1 + gamma * g2 * xq2 * yq2,
        ])  # fmt: skip

    def d3r(x, y, z):
        xq1, xq2, xv1, xv2, xd = parts(x)
        yq1, yq2, yv1, yv2, yd = parts(y)
        zq1, zq2, zv1, zv2, zd = parts(z)
        sym2 = xd * yv2 * zv2 + yd * xv2 * zv2 + zd * xv2 * yv2
        sym1 = xd * yv1 * zv1 + yd * xv1 * zv1 + zd * xv1 * yv1
        return np.array([
            lam * c * f3 * xd * yd * zd - 2.0 * s1 * sym2 + 3.0 * gamma * g3 * xq1 * yq1 * zq1,
            2.0 * s1 * sym1 + gamma * g3 * xq2 * yq2 * zq2,
        ])  # fmt: skip

    def dee(x):
        return x[0] - x[1]

    def bilinear(x, y):
        x, y = np.asarray(x), np.asarray(y)
        acc = w1 @ dr(y) * dee(x) + w1 @ dr(x) * dee(y) + w0 @ d2r(x, y)
        return np.concatenate([np.zeros(2, dtype=acc.dtype), acc])

    def trilinear(x, y, z):
        x, y, z = np.asarray(x), np.asarray(y), np.asarray(z)
        acc = (
            w2 @ dr(z) * dee(x) * dee(y) + w2 @ dr(y) * dee(x) * dee(z) + w2 @ dr(x) * dee(y) * dee(z)
            + w1 @ d2r(y, z) * dee(x) + w1 @ d2r(x, z) * dee(y) + w1 @ d2r(x, y) * dee(z)
            + w0 @ d3r(x, y, z)
        )  # fmt: skip
        return np.concatenate([np.zeros(2, dtype=acc.dtype), acc])

    a = np.zeros((4, 4))
    a[0, 2] = a[1, 3] = 1.0
    for j in range(4):
        a[2:, j] = w0 @ dr(np.eye(4)[j])
    return a, bilinear, trilinear


# ------------------------------------------------------------------ derivative forms


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("gamma", [0.0, 0.1])
def test_generated_forms_equal_the_hand_derivation(variant, gamma):
    """A, B and C from the generated Taylor pieces equal the hand-derived ones."""
    rng = np.random.default_rng(RNG_SEED)
    values = dict(lam=1.6, mu=0.5, c=1.5, kappa=0.8, beta=1.3, gamma=gamma)
    a_h, b_h, c_h = hand_forms(variant, **values)
    lam = values.pop("lam")
    a, b, c = derivative_forms(ziegler(variant), lam, **values)
    np.testing.assert_allclose(a, a_h, atol=1e-12)
    for _ in range(5):
        x, y, z = (_random_complex(rng) for _ in range(3))
        np.testing.assert_allclose(b(x, y), b_h(x, y), atol=1e-12)
        assert np.all(b(x, y) == 0)  # odd in y
        expected = c_h(x, y, z)
        assert np.abs(expected).max() > 1e-2  # the test is not vacuous
        np.testing.assert_allclose(c(x, y, z), expected, atol=1e-12 * np.abs(expected).max())
        np.testing.assert_allclose(c(y, z, x), expected, atol=1e-12 * np.abs(expected).max())  # symmetric


@pytest.mark.parametrize(("name", "n_links"), [("ziegler", None), ("chain", 3)])
@pytest.mark.parametrize("variant", VARIANTS)
def test_forms_analytic_vs_numeric(name, n_links, variant):
    """The generated forms against finite differences of the vector field itself."""
    model = get_model(name, variant, n_links)
    size = 2 * model.n_dof
    rng = np.random.default_rng(RNG_SEED)
    values = dict(mu=0.5, c=1.5, kappa=0.8, beta=1.3, gamma=0.1)
    a_an, b_an, c_an = derivative_forms(model, 1.2, **values)
    a_fd, b_fd, c_fd = derivative_forms(model, 1.2, method="numeric", **values)
    np.testing.assert_allclose(a_fd, a_an, atol=1e-9)
    np.testing.assert_allclose(a_an, model.jacobian(model.batch(lam=1.2, **values))[0], atol=1e-12)
    for _ in range(3):
        x, y, z = (_random_complex(rng, size) for _ in range(3))
        np.testing.assert_allclose(b_fd(x, y), b_an(x, y), atol=1e-7)
        expected = c_an(x, y, z)
        assert np.abs(expected).max() > 1e-2
        np.testing.assert_allclose(c_fd(x, y, z), expected, rtol=0, atol=1e-7 * np.abs(expected).max())


# ------------------------------------------------------------------ l1


def _hand_l1(variant, mu, kappa, beta, gamma=0.0, c=1.0):
    from pipeline.analysis.hopf import first_lyapunov_coefficient

    lam_cr = hopf_point(ziegler(variant), mu=mu, kappa=kappa, beta=beta, gamma=gamma, c=c).lam_cr
    return first_lyapunov_coefficient(*hand_forms(variant, lam_cr, mu, c, kappa, beta, gamma))[0]


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize(("mu", "kappa", "beta"), POINTS)
def test_l1_generated_vs_hand_and_numeric(variant, mu, kappa, beta):
    model = ziegler(variant)
    analytic = hopf_point(model, mu=mu, kappa=kappa, beta=beta)
    numeric = hopf_point(model, method="numeric", mu=mu, kappa=kappa, beta=beta)
    assert analytic.l1 == pytest.approx(_hand_l1(variant, mu, kappa, beta), rel=1e-10)
    assert numeric.l1 == pytest.approx(analytic.l1, rel=1e-6)
    assert numeric.omega == pytest.approx(analytic.omega, rel=1e-9)
    assert numeric.type == analytic.type


def test_known_values_of_the_two_bar_column():
    """l1 of the original hand-derived implementation (kappa = beta = 1, c = 1)."""
    assert hopf_point(ziegler(), mu=0.1).l1 == pytest.approx(-0.016796563543402185, rel=1e-10)
    point = hopf_point(ziegler(), mu=0.5, kappa=0.3, beta=2.0)
    assert point.l1 == pytest.approx(-0.044871661516588626, rel=1e-10)
    assert point.amplitude_q2_coeff == pytest.approx(3.8905639798473146, rel=1e-8)


@pytest.mark.parametrize(("mu", "kappa", "beta"), POINTS)
@pytest.mark.parametrize("gamma", [0.0, 0.1])
def test_cubic_and_exact_share_l1(mu, kappa, beta, gamma):
    """The cubic variant is the third-order truncation of the exact equations, so
    the two agree to the order l1 needs (gravity included)."""
    cubic = hopf_point(ziegler("cubic"), mu=mu, kappa=kappa, beta=beta, gamma=gamma)
    exact = hopf_point(ziegler("exact"), mu=mu, kappa=kappa, beta=beta, gamma=gamma)
    assert exact.lam_cr == cubic.lam_cr
    assert exact.l1 == pytest.approx(cubic.l1, rel=1e-12)
    assert exact.amplitude_q1_coeff == pytest.approx(cubic.amplitude_q1_coeff, rel=1e-9)


def test_supercritical_over_the_paper_range():
    """Scan mu in [0.05, 3] (kappa = beta = 1): l1 < 0 throughout, so the boundary is
    a supercritical Hopf bifurcation (no subcritical branch to test)."""
    for mu in np.linspace(0.05, 3.0, 16):
        point = hopf_point(ziegler(), mu=float(mu))
        assert point.type == "supercritical"
        assert point.l1 < 0


def test_report_table_is_consistent():
    """The l1 table of the report: both variants and methods agree at every mu."""
    for mu in TABLE_MU:
        values = [hopf_point(ziegler(v), method=k, mu=mu).l1 for v in VARIANTS for k in ("analytic", "numeric")]
        np.testing.assert_allclose(values, values[0], rtol=1e-6)


def test_time_scale_invariance():
    """With mu / sqrt(c) fixed, lam_cr, omega / sqrt(c), slope / sqrt(c), the type and
    the amplitude coefficients do not depend on c (l1's magnitude does, via <q, q> = 1
    on a state mixing rad and rad/s)."""
    base = hopf_point(ziegler(), mu=0.5, c=1.0)
    for c in (0.25, 9.0):
        scaled = hopf_point(ziegler(), mu=0.5 * math.sqrt(c), c=c)
        assert scaled.lam_cr == pytest.approx(base.lam_cr, rel=1e-12)
        assert scaled.omega / math.sqrt(c) == pytest.approx(base.omega, rel=1e-10)
        assert scaled.growth_rate_slope / math.sqrt(c) == pytest.approx(base.growth_rate_slope, rel=1e-7)
        assert scaled.type == base.type
        np.testing.assert_allclose(scaled.amplitude_coeffs, base.amplitude_coeffs, rtol=1e-7)


def test_every_value_has_its_unit():
    """units() names one unit per to_dict value: omega rad/s, l1 none (its magnitude
    follows the time scale: below), the slope 1/s, the amplitude coefficients rad, the
    parameters their ParameterSpec's, the load, the model and the type none."""
    model = get_model("chain", "cubic", 3)
    point = hopf_point(model, mu=0.5)
    units = point.units(model)
    assert list(units) == list(point.to_dict())
    assert (units["omega"], units["l1"], units["growth_rate_slope"]) == ("rad/s", "", "1/s")
    assert {units[f"amplitude_q{k}_coeff"] for k in (1, 2, 3)} == {"rad"}
    assert (units["mu"], units["eta"], units["c"], units["tip_mass"]) == ("1/s", "1/s", "1/s²", "")
    assert units["lam_cr"] == units["model"] == units["type"] == ""


def test_l1_follows_the_time_scale_and_the_amplitudes_do_not():
    """c is a time scale: with mu scaled by sqrt(c) the Hopf load and the amplitude
    coefficients (rad) stay, omega and the slope scale by sqrt(c), and l1 changes by
    (1 + omega_0^2) / (1 + omega^2), which is why it is printed without a unit."""
    model = get_model("ziegler", "cubic")
    base = hopf_point(model, mu=0.1)
    for c in (4.0, 9.0):
        scaled = hopf_point(model, mu=0.1 * math.sqrt(c), c=c)
        assert scaled.lam_cr == pytest.approx(base.lam_cr, rel=1e-9)
        assert scaled.omega == pytest.approx(base.omega * math.sqrt(c), rel=1e-9)
        ratio = (1 + base.omega**2) / (1 + scaled.omega**2)
        assert scaled.l1 == pytest.approx(base.l1 * ratio, rel=1e-3)
        np.testing.assert_allclose(scaled.amplitude_coeffs, base.amplitude_coeffs, rtol=1e-3)


# ------------------------------------------------------------------ the chain


@pytest.mark.parametrize("variant", VARIANTS)
def test_chain_of_two_links_has_the_two_bar_hopf_point(variant):
    two = hopf_point(get_model("chain", variant, 2), mu=0.5, kappa=0.7, beta=1.5, gamma=0.05)
    ref = hopf_point(ziegler(variant), mu=0.5, kappa=0.7, beta=1.5, gamma=0.05)
    assert two.lam_cr == pytest.approx(ref.lam_cr, rel=1e-12)
    assert two.l1 == pytest.approx(ref.l1, rel=1e-10)
    np.testing.assert_allclose(two.amplitude_coeffs, ref.amplitude_coeffs, rtol=1e-9)


@pytest.mark.slow
def test_chain_of_five_links():
    """N = 5: the generated l1 agrees with finite differences; every coordinate has
    an amplitude coefficient."""
    model = get_model("chain", "exact", 5)
    analytic = hopf_point(model, mu=0.05)
    numeric = hopf_point(model, method="numeric", mu=0.05)
    assert numeric.l1 == pytest.approx(analytic.l1, rel=1e-5)
    assert len(analytic.amplitude_coeffs) == 5
    assert analytic.type in ("supercritical", "subcritical")
    data = analytic.to_dict()
    assert {f"amplitude_q{k}_coeff" for k in range(1, 6)} <= set(data)
    assert data["model"] == "chain5-exact" and data["eta"] == 0.0


# ------------------------------------------------------------------ linear data


@pytest.mark.parametrize("c", [1.0, 4.0])
@pytest.mark.parametrize("mu", [0.05, 0.5, 1.0, 2.0])
def test_lam_cr_and_omega_against_closed_form(mu, c):
    point = hopf_point(ziegler(), mu=mu, c=c)
    assert point.lam_cr == pytest.approx(41.0 / 28.0 + mu * mu / (2.0 * c), rel=1e-12)
    s = 1j * point.omega
    lam = point.lam_cr
    polynomial = 2 * s**4 + 7 * mu * s**3 + (mu**2 + c * (7 - 2 * lam)) * s**2 + 2 * mu * c * s + c**2
    assert abs(polynomial) <= 1e-10 * c**2
    # Imaginary part -7 mu w^3 + 2 mu c w = 0 gives w^2 = 2 c / 7.
    assert point.omega**2 == pytest.approx(2.0 * c / 7.0, rel=1e-12)


@pytest.mark.parametrize(("mu", "kappa", "beta"), POINTS)
def test_growth_rate_slope(mu, kappa, beta):
    model = ziegler()
    point = hopf_point(model, mu=mu, kappa=kappa, beta=beta)
    h = 1e-5
    lam = point.lam_cr + np.array([-h, h])
    abscissa = spectral_abscissa(model, model.batch(lam=lam, mu=mu, kappa=kappa, beta=beta))
    assert point.growth_rate_slope == pytest.approx((abscissa[1] - abscissa[0]) / (2 * h), rel=1e-6)
    # Eigenvalue perturbation: ds/dlam = <p, (dA/dlam) q> / <p, q>, A linear in lam.
    a0, a1 = model.jacobian(model.batch(lam=np.array([0.0, 1.0]), mu=mu, kappa=kappa, beta=beta))
    critical = model.jacobian(model.batch(lam=point.lam_cr, mu=mu, kappa=kappa, beta=beta))[0]
    _, q, p = critical_eigenvectors(critical)
    assert point.growth_rate_slope == pytest.approx(np.vdot(p, (a1 - a0) @ q).real, rel=1e-8)
    assert point.growth_rate_slope > 0


def test_eigenvector_normalisation():
    model = ziegler()
    a = model.jacobian(model.batch(lam=hopf_point(model, mu=0.7).lam_cr, mu=0.7))[0]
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
        hopf_point(ziegler(), mu=mu)
    with pytest.raises(ValueError, match="Krein"):
        hopf_point(get_model("chain", "exact", 3), mu=mu, eta=0.0)


def test_no_flutter_load():
    with pytest.raises(ValueError, match="no flutter load"):
        # gravity beyond the springs, damped: the s^1 coefficient mu (2 - 5 gamma) < 0, stable at no load
        hopf_point(ziegler(), mu=0.5, gamma=0.5)
    with pytest.raises(ValueError, match="no flutter load"):
        hopf_point(ziegler(), mu=20.0)  # lam_cr = 41/28 + 200 lies beyond the searched range
    with pytest.raises(ValueError, match="no flutter load"):
        hopf_point(get_model("chain", "exact", 1), mu=0.5)  # one link: the load does no work


def test_a_flutter_load_above_the_self_weight_restabilisation():
    """gamma 0.3 buckles the unloaded column (gamma > (5 - sqrt 13) / 6); the follower
    load restabilises it from lam = 5 - 3 gamma - 1/gamma = 0.7667 and it flutters at the
    Routh-Hurwitz load (41 + 14 mu^2 - 44 gamma + 13 gamma^2 - 35 gamma mu^2) / (7 (4 - 3 gamma))
    = 1.3753456 (mu 0.5), with omega^2 = a1 / a3 = 0.5 / 7 there (both from sympy by hand)."""
    mu, gamma = 0.5, 0.3
    point = hopf_point(ziegler(), mu=mu, gamma=gamma)
    expected = (41 + 14 * mu**2 - 44 * gamma + 13 * gamma**2 - 35 * gamma * mu**2) / (7 * (4 - 3 * gamma))
    assert point.lam_cr == pytest.approx(expected, rel=1e-9)
    assert point.omega == pytest.approx(np.sqrt(0.5 / 7), rel=1e-8)


def test_bad_method_and_parameter():
    with pytest.raises(ValueError, match="method"):
        hopf_point(ziegler(), method="symbolic", mu=0.5)
    with pytest.raises(TypeError, match="lam"):
        hopf_point(ziegler(), mu=0.5, lam=1.0)
    with pytest.raises(TypeError, match="eta"):
        hopf_point(ziegler(), mu=0.5, eta=1.0)


def test_to_dict_and_predicted_amplitude():
    point = hopf_point(ziegler(), mu=0.5)
    data = point.to_dict()
    keys = ("model", "mu", "lam_cr", "omega", "l1", "type", "amplitude_q1_coeff", "amplitude_q2_coeff",
            "growth_rate_slope")  # fmt: skip
    assert set(keys) <= set(data)
    assert json.loads(json.dumps(data, allow_nan=False)) == data
    assert point.mu == 0.5 and point.amplitude_q1_coeff == point.amplitude_coeffs[0]
    lam = point.lam_cr + np.array([-0.1, 0.0, 0.01, 0.04])
    q1, q2 = point.predicted_amplitude(lam)
    assert q1[0] == q1[1] == q2[0] == q2[1] == 0.0
    assert q1[3] == pytest.approx(2.0 * q1[2])
    assert q2[2] == pytest.approx(point.amplitude_q2_coeff * 0.1)
    subcritical = HopfPoint(
        model=point.model,
        parameters=point.parameters,
        lam_cr=point.lam_cr,
        omega=point.omega,
        l1=0.1,
        type="subcritical",
        growth_rate_slope=point.growth_rate_slope,
        amplitude_coeffs=(math.nan, math.nan),
    )
    q1, q2 = subcritical.predicted_amplitude(lam)
    assert np.isnan(q1).all() and np.isnan(q2).all()
    assert subcritical.to_dict()["amplitude_q1_coeff"] is None
    json.dumps(subcritical.to_dict(), allow_nan=False)


# ------------------------------------------------------------------ simulation


def _run(model, params, y0, t_end):
    from pipeline.classification.classify import Thresholds
    from pipeline.study.config import SolverConfig
    from pipeline.study.simulate import run_batch

    solver = SolverConfig(t_end=t_end, t_max=t_end, dt=None, engine=ENGINE)
    return run_batch(model, params, y0, solver, Thresholds())


def test_amplitude_from_the_predicted_cycle():
    """Started on the predicted cycle 2 Re(z q), the simulated orbit stays within 2 %
    of the prediction, and the relative error shrinks as lam -> lam_cr."""
    model, mu = ziegler(), 0.5
    point = hopf_point(model, mu=mu)
    assert point.type == "supercritical"
    _, q, _ = critical_eigenvectors(model.jacobian(model.batch(lam=point.lam_cr, mu=mu))[0])
    offsets = np.array([0.01, 0.02, 0.04])
    radius = point.amplitude_q1_coeff * np.sqrt(offsets) / (2.0 * abs(q[0]))
    y0 = np.ascontiguousarray(2.0 * np.real(np.outer(q, radius)))
    lam = point.lam_cr + offsets
    out = _run(model, model.batch(lam=lam, mu=mu), y0, 1000.0)
    predicted = point.predicted_amplitude(lam)
    for name, expected in zip(("amplitude_q1", "amplitude_q2"), predicted, strict=True):
        error = np.abs(out[name] / expected - 1.0)
        assert error.max() < 0.02, (name, error)
        assert error[0] < error[1] < error[2], (name, error)


@pytest.mark.slow
def test_amplitude_from_a_small_disturbance():
    """The paper's initial state 0.01 rad grows onto the cycle; its amplitude matches
    the prediction within 5 % and scales like sqrt(lam - lam_cr)."""
    model, mu = ziegler(), 0.5
    point = hopf_point(model, mu=mu)
    assert point.type == "supercritical"
    lam = point.lam_cr + np.array([0.01, 0.02])
    out = _run(model, model.batch(lam=lam, mu=mu), model.initial_state(2, q1_0=0.01, q2_0=0.01), 8000.0)
    predicted = point.predicted_amplitude(lam)
    for name, expected in zip(("amplitude_q1", "amplitude_q2"), predicted, strict=True):
        np.testing.assert_allclose(out[name], expected, rtol=0.05, err_msg=name)
        assert out[name][1] / out[name][0] == pytest.approx(math.sqrt(2.0), rel=0.03)
    assert out["growth_rate"][1] < 1e-3 * point.growth_rate_slope  # settled: flat envelope


def test_no_initial_state_dependence_below_the_boundary():
    """Supercritical, so no unstable cycle surrounds q = 0 below lam_cr: small and
    large disturbances (0.01 and 1 rad) both decay, the large one by a larger factor
    (the cubic terms add damping)."""
    model, mu = ziegler(), 0.5
    point = hopf_point(model, mu=mu)
    amplitudes = np.array([0.01, 1.0])
    params = model.batch(n=2, lam=point.lam_cr - 0.2, mu=mu)
    out = _run(model, params, model.initial_state(2, q1_0=amplitudes, q2_0=amplitudes), 600.0)
    assert list(out["label"]) == ["stable", "stable"]
    ratio = out["amplitude_q1"] / amplitudes
    assert ratio[1] < ratio[0] < 1.0
