"""Linear stability analysis: against the closed forms of model.md (the two-bar
column), Routh-Hurwitz built independently with numpy polynomials, and the chain of
N = 2 links against ziegler."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.analysis.linear import (
    critical_load,
    damping_names,
    default_lam_max,
    eigenvalues,
    first_order,
    flutter_load,
    jacobian,
    linear_label,
    spectral_abscissa,
    squared_frequencies,
    stability_margin,
    stability_window,
    stable_intervals,
    vanishing_damping_estimate,
    vanishing_damping_load,
)
from pipeline.models import get_model

UNDAMPED = 3.5 - np.sqrt(2.0)
VANISHING = 41.0 / 28.0
ZIEGLER = get_model("ziegler", "cubic")


def closed_form(mu, c):
    return 41.0 / 28.0 + mu**2 / (2.0 * c)


def test_undamped_flutter_load_is_seven_halves_minus_root_two():
    assert flutter_load(ZIEGLER, mu=0.0)[0] == pytest.approx(UNDAMPED, rel=1e-12)
    lam, kind = critical_load(ZIEGLER, mu=0.0)
    assert kind[0] == "flutter" and lam[0] == pytest.approx(UNDAMPED, rel=1e-12)


@pytest.mark.parametrize("c", [0.25, 1.0, 3.0, 10.0])
def test_undamped_load_does_not_depend_on_stiffness(c):
    assert flutter_load(ZIEGLER, mu=0.0, c=c)[0] == pytest.approx(UNDAMPED, rel=1e-12)


def test_damped_boundary_matches_routh_hurwitz_for_many_points():
    rng = np.random.default_rng(7)
    mu = rng.uniform(0.01, 3.0, 200)
    c = np.exp(rng.uniform(np.log(0.1), np.log(10.0), 200))
    np.testing.assert_allclose(flutter_load(ZIEGLER, mu=mu, c=c), closed_form(mu, c), rtol=1e-8)


def test_vanishing_damping_limit_and_herrmann_jong_ratio():
    limit, error = vanishing_damping_estimate(ZIEGLER)
    assert limit[0] == pytest.approx(VANISHING, rel=1e-10)
    assert error[0] < 1e-10
    assert limit[0] / flutter_load(ZIEGLER, mu=0.0)[0] == pytest.approx(0.70203, abs=1e-5)


def test_characteristic_polynomial_of_the_jacobian():
    """model.md: 2 s^4 + 7 mu s^3 + (mu^2 + c (7 - 2 lam)) s^2 + 2 mu c s + c^2."""
    lam, mu, c = 2.3, 0.7, 1.9
    coefficients = np.poly(jacobian(ZIEGLER, ZIEGLER.batch(lam=lam, mu=mu, c=c))[0])
    expected = np.array([2.0, 7 * mu, mu**2 + c * (7 - 2 * lam), 2 * mu * c, c**2]) / 2.0
    np.testing.assert_allclose(coefficients, expected, rtol=1e-12, atol=1e-12)


def test_undamped_eigenvalues_are_the_roots_of_the_polynomial():
    """At mu = 0 the eigenvalues come from the squared frequencies; they are still the
    roots of 2 s^4 + c (7 - 2 lam) s^2 + c^2, exactly on the axis below the load."""
    lam, c = np.array([1.0, 2.0, 3.0]), 1.7
    s = eigenvalues(ZIEGLER, ZIEGLER.batch(lam=lam, mu=0.0, c=c))
    for row, load in zip(s, lam, strict=True):
        residual = 2 * row**4 + c * (7 - 2 * load) * row**2 + c**2
        np.testing.assert_allclose(residual, 0.0, atol=1e-12)
    assert np.all(s[:2].real == 0.0)
    assert s[2].real.max() > 0


@settings(max_examples=40, deadline=None)
@given(
    mu=st.floats(0.05, 2.0),
    kappa=st.floats(0.2, 5.0),
    beta=st.floats(0.05, 20.0),
    gamma=st.floats(0.0, 0.3),
)
def test_boundary_is_where_the_abscissa_changes_sign(mu, kappa, beta, gamma):
    """Where no closed form exists the boundary still separates decay from growth."""
    lam = flutter_load(ZIEGLER, mu=mu, kappa=kappa, beta=beta, gamma=gamma)[0]
    if np.isnan(lam):
        return
    below = ZIEGLER.batch(lam=lam * (1 - 1e-6), mu=mu, kappa=kappa, beta=beta, gamma=gamma)
    above = ZIEGLER.batch(lam=lam * (1 + 1e-6), mu=mu, kappa=kappa, beta=beta, gamma=gamma)
    assert spectral_abscissa(ZIEGLER, below)[0] < 0 < spectral_abscissa(ZIEGLER, above)[0]


def test_kappa_changes_the_boundary_consistently_with_the_polynomial():
    """Independent check for kappa != 1: Routh-Hurwitz on det(M0 s^2 + C s + S) built
    symbolically by numpy polynomial products."""
    mu, kappa, beta = 0.4, 2.0, 0.5
    lam_cr = flutter_load(ZIEGLER, mu=mu, kappa=kappa, beta=beta)[0]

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
    lam, kind = critical_load(ZIEGLER, mu=mu)
    s = eigenvalues(ZIEGLER, ZIEGLER.batch(lam=lam, mu=mu))
    critical = s[np.arange(3), np.argmax(s.real, axis=1)]
    assert np.all(np.abs(critical.imag) > 0.1)
    assert list(kind) == ["flutter"] * 3


def test_labels_and_margin_signs():
    params = ZIEGLER.batch(lam=[1.0, 4.0, 1.0, 3.0], mu=[0.1, 2.0, 0.0, 0.0])
    assert list(linear_label(ZIEGLER, params)) == ["stable", "flutter", "neutral", "flutter"]
    assert list(linear_label(ZIEGLER, params, spectral_abscissa(ZIEGLER, params))) == [
        "stable", "flutter", "neutral", "flutter"]  # fmt: skip
    margin = stability_margin(ZIEGLER, params)
    assert margin[0] > 0 and margin[1] < 0 and margin[2] > 0 and margin[3] < 0


def test_undamped_margin_is_the_two_by_two_discriminant_test():
    """For N = 2 the undamped margin is min(tr, det, tr^2 - 4 det)-like: its sign is
    that of the discriminant near the load, and it vanishes there."""
    lam = np.array([UNDAMPED - 1e-3, UNDAMPED + 1e-3])
    margin = stability_margin(ZIEGLER, ZIEGLER.batch(lam=lam, mu=0.0))
    mass = np.array([[3.0, 1.0], [1.0, 1.0]])
    for value, load in zip(margin, lam, strict=True):
        a = np.linalg.solve(mass, [[2 - load, load - 1], [-1, 1]])
        assert np.sign(value) == np.sign(np.trace(a) ** 2 - 4 * np.linalg.det(a))
        assert value == pytest.approx(np.trace(a) ** 2 - 4 * np.linalg.det(a), rel=1e-6)


def test_divergence_by_gravity():
    """Gravity beyond the springs: undamped and damped, q = 0 is statically unstable
    at lam = 0 (a real eigenvalue), labelled divergence; no critical load."""
    params = ZIEGLER.batch(lam=0.0, mu=[0.0, 0.5], gamma=5.0)
    assert list(linear_label(ZIEGLER, params)) == ["divergence", "divergence"]
    x = squared_frequencies(ZIEGLER, params.take(np.array([0])))[0]
    assert np.all(x.imag == 0) and x.real.min() < 0
    lam, kind = critical_load(ZIEGLER, mu=0.5, gamma=5.0)
    assert np.isnan(lam[0]) and kind[0] == "none"


def test_chain_of_one_link():
    """One link: the follower force does no work (sin(q_1 - q_1) = 0), so there is no
    critical load (NaN, searched up to lam_max); gravity beyond the spring is divergence."""
    chain1 = get_model("chain", "exact", 1)
    assert np.isnan(flutter_load(chain1, mu=0.0)[0]) and np.isnan(flutter_load(chain1, mu=0.1)[0])
    # gamma below the spring: stable, neutral; above: divergence.
    params = chain1.batch(lam=0.0, mu=0.0, gamma=[0.5, 2.0])  # V = c q^2/2 + gamma m cos q, m = 1
    assert list(linear_label(chain1, params)) == ["neutral", "divergence"]


def test_vanishing_damping_depends_on_the_damping_distribution():
    lam_0 = vanishing_damping_load(ZIEGLER, beta=np.array([0.1, 1.0, 10.0]))
    assert lam_0[1] == pytest.approx(VANISHING, rel=1e-10)
    assert not np.allclose(lam_0[0], lam_0[2])
    # each limit is the limit of the finite-mu boundaries
    for beta, limit in zip([0.1, 1.0, 10.0], lam_0, strict=True):
        assert flutter_load(ZIEGLER, mu=1e-4, beta=beta)[0] == pytest.approx(limit, rel=1e-6)


def test_unstable_without_load_gives_nan():
    assert np.isnan(flutter_load(ZIEGLER, mu=0.5, gamma=5.0)[0])


# Self-weight beyond the springs (kappa = beta = c = 1). With sympy, from
# det(M0 s^2 + mu D s + K - gamma G - lam B) = 2 s^4 + 7 mu s^3 + (7 - 6 gamma - 2 lam + mu^2) s^2
#   + mu (2 - 5 gamma) s + (1 - 5 gamma + 3 gamma^2 + gamma lam):
# the constant term (det S) vanishes at lam = 5 - 3 gamma - 1/gamma (divergence below it;
# at lam = 0 for gamma = (5 - sqrt 13)/6); Routh-Hurwitz H3 = 0 at the damped boundary
# lam = (41 + 14 mu^2 - 44 gamma + 13 gamma^2 - 35 gamma mu^2) / (7 (4 - 3 gamma)); the undamped
# quadratic in x = s^2 has a double root (flutter) where (7 - 6 gamma - 2 lam)^2 = 8 det S.
GRAVITY_ONSET = (5.0 - np.sqrt(13.0)) / 6.0


def restabilising(gamma):
    return 5.0 - 3.0 * gamma - 1.0 / gamma


def damped_gravity_boundary(mu, gamma):
    return (41 + 14 * mu**2 - 44 * gamma + 13 * gamma**2 - 35 * gamma * mu**2) / (7 * (4 - 3 * gamma))


def undamped_gravity_boundary(gamma):
    b = 28.0 - 16.0 * gamma  # 4 lam^2 - b lam + (7 - 6 gamma)^2 - 8 (1 - 5 gamma + 3 gamma^2) = 0
    c = (7.0 - 6.0 * gamma) ** 2 - 8.0 * (1.0 - 5.0 * gamma + 3.0 * gamma**2)
    return (b - np.sqrt(b * b - 16.0 * c)) / 8.0


@pytest.mark.parametrize("gamma", [0.24, 0.3])
def test_self_weight_buckling_restabilised_by_the_follower_force(gamma):
    """Unstable (divergence) unloaded, stable on [lam_stable, lam_cr), flutter above:
    against the closed forms above."""
    mu = np.array([0.0, 0.5, 1.0])
    window = stability_window(ZIEGLER, mu=mu, gamma=gamma)
    np.testing.assert_allclose(window.lam_stable, restabilising(gamma), rtol=1e-12)
    assert list(window.below) == ["divergence"] * 3 and list(window.kind) == ["flutter"] * 3
    expected = [undamped_gravity_boundary(gamma), *damped_gravity_boundary(mu[1:], gamma)]
    np.testing.assert_allclose(window.lam_cr, expected, rtol=1e-10)
    lam, kind = critical_load(ZIEGLER, mu=mu, gamma=gamma)  # the same end of the window
    np.testing.assert_array_equal(lam, window.lam_cr)


def test_gravity_window_against_a_dense_eigenvalue_scan():
    """Independent of the search: numpy eigenvalues of the first-order matrices on a
    lam grid of step 1e-3 change sign where the window says (within a step)."""
    lam = np.arange(0.0, 3.0, 1e-3)
    for mu in (0.0, 0.5):
        mass, damping, stiffness, _ = ZIEGLER.linear_matrices(ZIEGLER.batch(lam=lam, mu=mu, gamma=0.3))
        abscissa = np.linalg.eigvals(first_order(mass, damping, stiffness)).real.max(axis=1)
        stable = abscissa < (1e-6 if mu == 0 else 0.0)  # undamped: rounding around 0
        changes = lam[1:][stable[1:] != stable[:-1]]
        window = stability_window(ZIEGLER, mu=mu, gamma=0.3)
        np.testing.assert_allclose(changes, [window.lam_stable[0], window.lam_cr[0]], atol=1.5e-3)


def test_gravity_onset_and_unchanged_cases():
    """Just below the onset q = 0 is stable unloaded (lam_stable = 0, below 'none'); just
    above it divergence below a small lam_stable; the classical loads are unchanged."""
    window = stability_window(ZIEGLER, mu=0.5, gamma=[GRAVITY_ONSET - 1e-3, GRAVITY_ONSET + 1e-3, 0.0])
    assert window.lam_stable[0] == 0.0 and window.below[0] == "none"
    assert window.lam_stable[1] == pytest.approx(restabilising(GRAVITY_ONSET + 1e-3), rel=1e-9)
    assert window.below[1] == "divergence" and window.lam_stable[2] == 0.0
    assert window.lam_cr[2] == pytest.approx(closed_form(0.5, 1.0), rel=1e-12)


def test_stable_intervals():
    """Every stable interval: one window with gravity, [0, lam_cr) without, none when
    never stable (gamma 0.5: mu (2 - 5 gamma) < 0, Hurwitz fails), to lam_max (NaN end)
    for the chain of one link."""
    (gravity,), (plain,), (never,) = (stable_intervals(ZIEGLER, mu=0.5, gamma=g) for g in (0.3, 0.0, 0.5))
    assert gravity == [pytest.approx((restabilising(0.3), damped_gravity_boundary(0.5, 0.3)), rel=1e-10)]
    assert plain == [pytest.approx((0.0, closed_form(0.5, 1.0)), rel=1e-12)]
    assert never == []
    window = stability_window(ZIEGLER, mu=0.5, gamma=0.5)
    assert np.isnan(window.lam_stable[0]) and np.isnan(window.lam_cr[0])
    assert window.below[0] == "divergence" and window.kind[0] == "none"
    ((start, end),) = stable_intervals(get_model("chain", "exact", 1), mu=0.1)[0]
    assert start == 0.0 and np.isnan(end)


def test_boundary_api_and_cli_report_the_window(capsys):
    """pipeline.boundary and `pipeline boundary` carry lam_stable and below; the
    columns of the cases that worked keep their meaning."""
    import json

    import pipeline
    from pipeline.cli import main

    table = pipeline.boundary(gamma=[0.3, 0.0], mu=[0.5, 0.5])
    assert list(table.columns) == ["mu", "gamma", "lam_cr", "p_cr", "kind", "lam_stable", "p_stable", "below"]
    assert table["lam_cr"].tolist() == pytest.approx([damped_gravity_boundary(0.5, 0.3), closed_form(0.5, 1.0)])
    assert table["lam_stable"].tolist() == pytest.approx([restabilising(0.3), 0.0])
    assert table["below"].tolist() == ["divergence", "none"] and table["kind"].tolist() == ["flutter", "flutter"]
    assert main(["boundary", "--gamma", "0.3", "--mu", "0", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["lam_cr"] == pytest.approx([undamped_gravity_boundary(0.3), damped_gravity_boundary(0.5, 0.3)])
    assert out["lam_stable"] == pytest.approx([restabilising(0.3)] * 2) and out["below"] == ["divergence"] * 2
    assert main(["boundary", "--gamma", "0.3", "--mu", "0.5"]) == 0
    header, row = capsys.readouterr().out.splitlines()
    assert header.split()[-2:] == ["lam_stable", "below"] and "nan" not in row and row.split()[-1] == "divergence"


def test_lam_is_not_a_fixed_value():
    with pytest.raises(TypeError, match="lam"):
        flutter_load(ZIEGLER, lam=1.0)


# ------------------------------------------------------------------ the chain


def test_default_scan_range_scales_with_n_squared():
    assert default_lam_max(ZIEGLER) == 60.0
    assert default_lam_max(get_model("chain", "exact", 20)) == pytest.approx(60.0 / 100.0)


@pytest.mark.parametrize("variant", ["cubic", "exact"])
def test_chain_of_two_links_is_ziegler(variant):
    chain = get_model("chain", variant, 2)
    rng = np.random.default_rng(3)
    values = dict(
        lam=rng.uniform(0, 4, 20), mu=rng.uniform(0, 2, 20), c=rng.uniform(0.5, 3, 20),
        kappa=rng.uniform(0.3, 3, 20), beta=rng.uniform(0, 3, 20), gamma=rng.uniform(0, 0.3, 20),
    )  # fmt: skip
    mu = values["mu"].copy()
    mu[:5] = 0.0
    values["mu"] = mu
    zig = get_model("ziegler", variant)
    np.testing.assert_allclose(
        np.sort_complex(eigenvalues(chain, chain.batch(**values))),
        np.sort_complex(eigenvalues(zig, zig.batch(**values))),
        atol=1e-12,
    )
    fixed = {k: v for k, v in values.items() if k != "lam"}
    np.testing.assert_allclose(flutter_load(chain, **fixed), flutter_load(zig, **fixed), rtol=1e-12)
    assert flutter_load(chain, mu=0.0)[0] == pytest.approx(UNDAMPED, rel=1e-12)
    assert vanishing_damping_load(chain)[0] == pytest.approx(VANISHING, rel=1e-10)


def test_chain_damping_parameters():
    """Joint damping destabilises (the paradox); the external damping of the chain
    acts on the masses' velocities, so C = eta M0 (mass-proportional): the
    eigenvalues only shift by -eta / 2 to first order and its vanishing limit is
    the undamped load exactly; a mixed direction lies in between."""
    chain = get_model("chain", "exact", 3)
    assert damping_names(chain) == ("mu", "eta")
    assert damping_names(ZIEGLER) == ("mu",)
    internal = vanishing_damping_load(chain)[0]
    external = vanishing_damping_load(chain, mu=0.0, eta=1.0)[0]
    mixed = vanishing_damping_load(chain, mu=1.0, eta=1.0)[0]
    undamped = flutter_load(chain, mu=0.0)[0]
    assert internal < 0.7 * undamped
    assert external == pytest.approx(undamped, rel=1e-9)
    assert internal < mixed < undamped
    mass, damping, _, _ = chain.linear_matrices(chain.batch(mu=0.0, eta=0.3))
    np.testing.assert_allclose(damping, 0.3 * mass, atol=1e-14)
    assert flutter_load(chain, mu=1e-5)[0] == pytest.approx(internal, rel=1e-6)
    with pytest.raises(ValueError, match="direction"):
        vanishing_damping_load(chain, mu=0.0, eta=0.0)


def _lumped_chain(n, lam):
    """M0, S of the lumped uniform chain written from model.md directly (masses 2..2, 1
    in units of m; unit springs; thrust lam along the last link): independent of the
    generated code. M0_jk = sum_{i >= max(j, k)} m_i; S = K - lam B with K the
    tridiagonal spring matrix and B_jN = -1 for j < N, B_jj = 1 for j < N."""
    masses = np.array([2.0] * (n - 1) + [1.0])
    tail = np.cumsum(masses[::-1])[::-1]
    index = np.arange(n)
    mass = tail[np.maximum.outer(index, index)]
    springs = np.zeros((n, n))
    for i in range(n):  # spring i between link i-1 and link i (i = 0: the support)
        springs[i, i] += 1.0
        if i > 0:
            springs[i - 1, i - 1] += 1.0
            springs[i - 1, i] -= 1.0
            springs[i, i - 1] -= 1.0
    follower = np.zeros((n, n))  # Q_j = lam sin(q_j - q_N) -> dQ/dq
    for j in range(n - 1):
        follower[j, j] = 1.0
        follower[j, n - 1] = -1.0
    return mass, springs - lam * follower


@pytest.mark.parametrize("n", [2, 3, 4, 6])
def test_chain_undamped_load_against_a_hand_built_chain(n):
    """The hand-built undamped chain loses stability where its squared frequencies
    stop being real: bracket its first collision by a fine scan and compare."""
    lam_cr = flutter_load(get_model("chain", "exact", n), mu=0.0)[0]

    def stable(lam):
        mass, stiffness = _lumped_chain(n, lam)
        x = np.linalg.eigvals(np.linalg.solve(mass, stiffness))
        return bool(np.all(np.abs(x.imag) <= 1e-9 * np.abs(x)) and np.all(x.real > 0))

    assert stable(lam_cr * (1 - 1e-7)) and not stable(lam_cr * (1 + 1e-7))
