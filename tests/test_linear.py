"""Linear flutter analysis against the closed forms of model.md."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.analysis.linear import (
    eigenvalues,
    flutter_load,
    jacobian,
    linear_label,
    spectral_abscissa,
    stability_margin,
    vanishing_damping_load,
)
from pipeline.models.legacy import Parameters

UNDAMPED = 3.5 - np.sqrt(2.0)
VANISHING = 41.0 / 28.0


def closed_form(mu, c):
    return 41.0 / 28.0 + mu**2 / (2.0 * c)


def test_undamped_flutter_load_is_seven_halves_minus_root_two():
    assert flutter_load(0.0)[0] == pytest.approx(UNDAMPED, rel=1e-12)


@pytest.mark.parametrize("c", [0.25, 1.0, 3.0, 10.0])
def test_undamped_load_does_not_depend_on_stiffness(c):
    assert flutter_load(0.0, c=c)[0] == pytest.approx(UNDAMPED, rel=1e-12)


def test_damped_boundary_matches_routh_hurwitz_for_many_points():
    rng = np.random.default_rng(7)
    mu = rng.uniform(0.01, 3.0, 200)
    c = np.exp(rng.uniform(np.log(0.1), np.log(10.0), 200))
    np.testing.assert_allclose(flutter_load(mu, c=c), closed_form(mu, c), rtol=1e-8)


def test_vanishing_damping_limit_and_herrmann_jong_ratio():
    limit = vanishing_damping_load()[0]
    assert limit == pytest.approx(VANISHING, rel=1e-10)
    assert limit / flutter_load(0.0)[0] == pytest.approx(0.70203, abs=1e-5)


def test_characteristic_polynomial_of_the_jacobian():
    """model.md: 2 s^4 + 7 mu s^3 + (mu^2 + c (7 - 2 lam)) s^2 + 2 mu c s + c^2."""
    lam, mu, c = 2.3, 0.7, 1.9
    coefficients = np.poly(jacobian(Parameters.batch(lam=lam, mu=mu, c=c))[0])
    expected = np.array([2.0, 7 * mu, mu**2 + c * (7 - 2 * lam), 2 * mu * c, c**2]) / 2.0
    np.testing.assert_allclose(coefficients, expected, rtol=1e-12, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    mu=st.floats(0.05, 2.0),
    kappa=st.floats(0.2, 5.0),
    beta=st.floats(0.05, 20.0),
    gamma=st.floats(0.0, 0.3),
)
def test_boundary_is_where_the_abscissa_changes_sign(mu, kappa, beta, gamma):
    """Where no closed form exists the boundary still separates decay from growth."""
    lam = flutter_load(mu, kappa=kappa, beta=beta, gamma=gamma)[0]
    if np.isnan(lam):
        return
    below = Parameters.batch(lam=lam * (1 - 1e-6), mu=mu, kappa=kappa, beta=beta, gamma=gamma)
    above = Parameters.batch(lam=lam * (1 + 1e-6), mu=mu, kappa=kappa, beta=beta, gamma=gamma)
    assert spectral_abscissa(below)[0] < 0 < spectral_abscissa(above)[0]


def test_kappa_changes_the_boundary_consistently_with_the_polynomial():
    """Independent check for kappa != 1: Routh-Hurwitz on det(M0 s^2 + C s + S) built
    symbolically by numpy polynomial products."""
    mu, kappa, beta = 0.4, 2.0, 0.5
    lam_cr = flutter_load(mu, kappa=kappa, beta=beta)[0]

    def hurwitz_margin(lam):
        m = [[3, 1], [1, 1]]
        cm = [[mu * (1 + beta), -mu * beta], [-mu * beta, mu * beta]]
        s = [[1 + kappa - lam, lam - kappa], [-kappa, kappa]]
        entry = [[np.poly1d([m[i][j], cm[i][j], s[i][j]]) for j in range(2)] for i in range(2)]
        a4, a3, a2, a1, a0 = (entry[0][0] * entry[1][1] - entry[0][1] * entry[1][0]).coeffs
        return a3 * a2 * a1 - a4 * a1**2 - a3**2 * a0

    assert hurwitz_margin(lam_cr * (1 - 1e-6)) > 0 > hurwitz_margin(lam_cr * (1 + 1e-6))


def test_no_divergence_only_flutter():
    """K - lam B is never singular (det = c^2): at the boundary the critical pair is complex."""
    mu = np.array([0.1, 1.0, 2.0])
    s = eigenvalues(Parameters.batch(lam=flutter_load(mu), mu=mu))
    critical = s[np.arange(3), np.argmax(s.real, axis=1)]
    assert np.all(np.abs(critical.imag) > 0.1)


def test_labels_and_margin_signs():
    params = Parameters.batch(lam=[1.0, 4.0, 1.0, 3.0], mu=[0.1, 2.0, 0.0, 0.0])
    assert list(linear_label(params)) == ["stable", "flutter", "neutral", "flutter"]
    margin = stability_margin(params)
    assert margin[0] > 0 and margin[1] < 0 and margin[2] > 0 and margin[3] < 0


def test_vanishing_damping_depends_on_the_damping_distribution():
    lam_0 = vanishing_damping_load(beta=np.array([0.1, 1.0, 10.0]))
    assert lam_0[1] == pytest.approx(VANISHING, rel=1e-10)
    assert not np.allclose(lam_0[0], lam_0[2])
    # each limit is the limit of the finite-mu boundaries
    for beta, limit in zip([0.1, 1.0, 10.0], lam_0, strict=True):
        assert flutter_load(1e-4, beta=beta)[0] == pytest.approx(limit, rel=1e-6)


def test_unstable_without_load_gives_nan():
    assert np.isnan(flutter_load(0.5, gamma=5.0)[0])
