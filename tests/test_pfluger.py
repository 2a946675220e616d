"""Tests of pipeline.analysis.pfluger (the Pflüger column, the damping distribution and
the type of the Hopf point along the boundary) against independent references:

* the two-link chain with a tip mass in closed form: with masses m1 at the joint and
  m2 at the tip, det(K - lam B - x M0) = m1 m2 x^2 - (m1 + m2 (5 - 2 lam)) x + 1, whose
  double root (the Krein collision) gives lam = (5 + r - 2 sqrt r) / 2, r = m1 / m2,
  so p = 4 lam = 2 (5 + r - 2 sqrt r) with r = 2 / (1 + 4 alpha) (derived by hand for
  this test; its minimum p = 8 where the mass ratio equals the stiffness ratio, r = 1,
  is Kirillov's result for Ziegler's pendulum, "Structural optimization of the
  Ziegler's pendulum: singularities and exact optimal solutions", arXiv:1101.0246);
* Beck's load 20.05 (Beck 1952) at alpha = 0, and at alpha -> infinity the
  clamped-pinned Euler load x^2, tan x = x (solved here with scipy), 20.19: the heavy
  tip stops translating and the follower force on a pinned tip is conservative;
* an eigenvalue search written here with numpy from ``model.linear_matrices``;
* mass-proportional damping C = eta M0: s^2 + eta s + x = 0 per squared frequency
  x = a + i b, unstable iff b^2 > eta^2 a (closed form), so the load tends to the
  undamped one as eta -> 0 and rises with eta;
* model.md's two-bar limits: 4 (7/2 - sqrt 2) undamped, 4 * 41/28 as joint damping vanishes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from pipeline.analysis import pfluger
from pipeline.models import get_model

BECK = 20.05  # Beck (1952), EI / L^2
CLAMPED_PINNED = brentq(lambda x: math.tan(x) - x, 4.4, 4.7) ** 2  # 20.1907...


def two_link_load(alpha: float) -> float:
    r = 2.0 / (1.0 + 4.0 * alpha)
    return 2.0 * (5.0 + r - 2.0 * math.sqrt(r))


def test_clamped_pinned_constant_matches_tan_x_equals_x():
    assert pfluger.CLAMPED_PINNED_LOAD == pytest.approx(CLAMPED_PINNED, rel=1e-6)


@pytest.mark.parametrize("alpha", [0.0, 0.1, 0.25, 1.0, 10.0, 1000.0])
def test_two_links_match_the_closed_form(alpha):
    p, kind = pfluger.tip_mass_loads(2, [alpha])
    assert kind[0] == "flutter"
    assert p[0] == pytest.approx(two_link_load(alpha), rel=1e-9)


def test_two_links_minimum_where_masses_are_in_the_stiffness_ratio():
    alphas = np.linspace(0.0, 1.0, 41)
    p, _ = pfluger.tip_mass_loads(2, alphas)
    assert alphas[np.argmin(p)] == pytest.approx(0.25)
    assert p.min() == pytest.approx(8.0, rel=1e-9)


def _numpy_flutter_p(n_links: int, **values) -> float:
    """Independent: bisection on 'every eigenvalue of M0^-1 S real and positive'."""
    model = get_model("chain", "exact", n_links)

    def stable(lam: float) -> bool:
        mass, _, stiffness, _ = model.linear_matrices(model.batch(lam=lam, mu=0.0, eta=0.0, **values))
        x = np.linalg.eigvals(np.linalg.solve(mass[0], stiffness[0]))
        return bool(np.all(np.abs(x.imag) <= 1e-9 * np.abs(x)) and np.all(x.real > 0))

    lo, hi = 0.0, 60.0 / n_links**2
    grid = np.linspace(lo, hi, 601)
    first = next(i for i, lam in enumerate(grid) if not stable(lam))
    lo, hi = grid[first - 1], grid[first]
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return n_links**2 * 0.5 * (lo + hi)


@pytest.mark.parametrize("alpha", [0.6, 5.0])
def test_five_links_match_a_separate_numpy_eigenvalue_search(alpha):
    p, _ = pfluger.tip_mass_loads(5, [alpha])
    assert p[0] == pytest.approx(_numpy_flutter_p(5, tip_mass=alpha), rel=1e-7)


@pytest.mark.slow
def test_extrapolated_beck_end_within_its_error_estimate():
    # Three doublings (N = 5, 10, 20) only, to stay fast: the Neville error estimate
    # (the change of the last step) bounds the distance to Beck's 20.05 within 2x.
    curve = pfluger.pfluger_curve([0.0], (5, 10, 20))
    assert abs(curve.limit[0] - BECK) < 2.0 * curve.error[0]
    assert curve.error[0] < 0.01 * BECK


@pytest.mark.slow
def test_pfluger_curve_ends_and_minimum():
    # N = 5, 10, 20, 40: error estimates ~0.01 (0.05 %). At alpha = 1e6 the column's
    # own mass is a 1e-6 perturbation: the load approaches 20.19 like alpha^-1/2
    # (0.053 then 0.017 from 1e4 to 1e5 to 1e6), leaving ~0.008: tolerance 0.1 %.
    curve = pfluger.pfluger_curve([0.0, 0.3, 0.6, 1.0, 10.0, 1e6])
    assert curve.limit[0] == pytest.approx(BECK, rel=1e-3)
    assert curve.limit[-1] == pytest.approx(CLAMPED_PINNED, rel=1e-3)
    assert min(curve.limit) < 0.82 * BECK  # the Pflüger dip: about 16.06 near alpha = 0.6
    assert curve.limit[2] < curve.limit[1] and curve.limit[2] < curve.limit[3] < curve.limit[4]


def test_beck_units_of_the_damping_direction():
    for n in (2, 5, 10):
        mu, eta = pfluger.beck_damping_direction(n, 1.0, 1.0)
        assert 2.0 * n**4 * float(eta) / float(mu) == pytest.approx(1.0)
        assert pfluger.beck_external_damping(n, float(eta)) == pytest.approx(1.0)


def test_external_damping_is_mass_proportional_without_tip_inertia():
    model = get_model("chain", "exact", 5)
    mass, damping, _, _ = model.linear_matrices(model.batch(lam=0.3, mu=0.0, eta=0.7, tip_mass=2.0))
    np.testing.assert_allclose(damping[0], 0.7 * mass[0], atol=1e-12)


@pytest.mark.parametrize("eta", [0.01, 0.1])
def test_mass_proportional_damping_load_matches_the_closed_form_criterion(eta):
    # C = eta M0: unstable iff some x = a + i b has b^2 > eta^2 a.
    n, alpha = 5, 1.0
    model = get_model("chain", "exact", n)
    p, _ = pfluger.tip_mass_loads(n, [alpha], eta=eta)

    def margin(lam: float) -> float:
        mass, _, stiffness, _ = model.linear_matrices(model.batch(lam=lam, mu=0.0, eta=0.0, tip_mass=alpha))
        x = np.linalg.eigvals(np.linalg.solve(mass[0], stiffness[0]))
        return float(np.max(x.imag**2 - eta**2 * x.real))

    lam = brentq(margin, p[0] / n**2 * 0.9, p[0] / n**2 * 1.1, xtol=1e-14)
    assert p[0] == pytest.approx(n**2 * lam, rel=1e-8)
    undamped, _ = pfluger.tip_mass_loads(n, [alpha])
    assert p[0] > undamped[0]


def test_umbrella_two_links_ends_are_model_md_limits():
    p, _ = pfluger.vanishing_direction_loads(2, [0.0, 90.0])
    assert p[0] == pytest.approx(4.0 * 41.0 / 28.0, rel=1e-6)
    assert p[1] == pytest.approx(4.0 * (3.5 - math.sqrt(2.0)), rel=1e-6)


def test_umbrella_rises_from_internal_to_external_damping():
    angles = [0.0, 30.0, 60.0, 85.0, 89.0, 90.0]
    p, _ = pfluger.vanishing_direction_loads(5, angles)
    assert np.all(np.diff(p) > 0)
    undamped, _ = pfluger.tip_mass_loads(5, [0.0])
    assert p[-1] == pytest.approx(undamped[0], rel=1e-6)  # C = eta M0: no paradox
    assert np.all(p[:-1] < undamped[0])


# The type of the Hopf point at mu_B = 1e-3: subcritical with a heavy tip (alpha = 10)
# and external damping 100x the internal one (Andersen & Thomsen 2002 report the
# switch to subcritical with increased external damping); supercritical for Beck's
# column with internal damping only. The sign must not depend on N.
@pytest.mark.parametrize("n_links", [2, 3, 5])
def test_sign_of_l1_is_stable_under_n(n_links):
    sub = pfluger.lyapunov_point(n_links, tip_mass=10.0, tip_inertia=0.0, ratio=100.0)
    sup = pfluger.lyapunov_point(n_links, tip_mass=0.0, tip_inertia=0.0, ratio=0.0)
    assert sub.type == "subcritical" and sub.l1 > 0
    assert sup.type == "supercritical" and sup.l1 < 0


@pytest.mark.slow
@pytest.mark.parametrize("n_links", [8, 10])
def test_sign_of_l1_is_stable_under_n_large(n_links):
    test_sign_of_l1_is_stable_under_n(n_links)


def test_l1_of_the_subcritical_point_agrees_between_methods():
    from pipeline.analysis.hopf import hopf_point

    mu, eta = pfluger.beck_damping_direction(3, 1e-3, 0.1)
    model = get_model("chain", "exact", 3)
    a = hopf_point(model, "analytic", mu=float(mu), eta=float(eta), tip_mass=10.0)
    b = hopf_point(model, "numeric", mu=float(mu), eta=float(eta), tip_mass=10.0)
    assert a.l1 > 0 and b.l1 == pytest.approx(a.l1, rel=1e-4)


def test_sign_changes_finds_the_switch():
    rows = pfluger.lyapunov_scan([3], [1.0, 10.0], [0.0], [1.0, 100.0])
    pairs = pfluger.sign_changes(rows)
    assert pairs and all(a.l1 * b.l1 < 0 for a, b in pairs)
    signs = pfluger.signs_by_point(rows)
    assert signs[(10.0, 0.0, 100.0)][3] == 1.0 and signs[(1.0, 0.0, 1.0)][3] == -1.0


def test_figures_are_drawn(tmp_path):
    from pipeline.report import pfluger_charts

    curve = pfluger.pfluger_curve([0.0, 1.0], (2, 3))
    signs = pfluger_charts.sign_map(3, [1.0, 10.0], [1.0, 100.0])
    fig = pfluger_charts.pfluger_figure(curve, signs)
    assert len(fig.axes) == 2
    u = pfluger.umbrella([0.0, 45.0, 90.0], (2, 3))
    assert len(pfluger_charts.umbrella_figure(u).axes) == 1


def test_external_damping_destabilises_once_it_is_not_mass_proportional():
    # A tip rotary inertia is not damped by eta, so C != eta M0 and the generic
    # destabilisation by vanishing damping (Kirillov and Verhulst) returns.
    fixed = {"tip_mass": 1.0, "tip_inertia": 0.1}
    p, _ = pfluger.vanishing_direction_loads(5, [90.0], **fixed)
    undamped, _ = pfluger.tip_mass_loads(5, [1.0], tip_inertia=0.1)
    assert p[0] < undamped[0]


@pytest.mark.slow
def test_subcritical_point_is_bistable_in_a_direct_simulation():
    # Independent of the l1 formula: 2 % below the linear flutter load, integrate the
    # exact equations (scipy) from half and from 1.5 times the unstable cycle the
    # normal form predicts (|z|^2 = -slope (lam - lam_cr) / (omega l1)). A subcritical
    # Hopf point means the small start decays and the large one grows.
    from scipy.integrate import solve_ivp

    from pipeline.analysis.hopf import critical_eigenvectors, hopf_point

    n = 2
    mu, eta = pfluger.beck_damping_direction(n, 1e-3, 0.1)
    fixed = {"mu": float(mu), "eta": float(eta), "tip_mass": 10.0}
    model = get_model("chain", "exact", n)
    h = hopf_point(model, **fixed)
    assert h.type == "subcritical"
    lam = 0.98 * h.lam_cr
    radius = math.sqrt(-h.growth_rate_slope * (lam - h.lam_cr) / (h.omega * h.l1))
    _, q, _ = critical_eigenvectors(model.jacobian(model.batch(lam=h.lam_cr, **fixed))[0])
    cycle = 2.0 * np.real(radius * q)
    params = model.batch(lam=lam, **fixed)
    period = 2.0 * math.pi / h.omega
    end = 40.0 * period

    def rate(_t, y):
        return model.derivative(params, y.reshape(-1, 1)).ravel()

    def late_amplitude(factor: float) -> float:
        sol = solve_ivp(rate, (0.0, end), factor * cycle, rtol=1e-8, atol=1e-11, dense_output=True)
        t = np.linspace(end - period, end, 200)
        return float(np.abs(sol.sol(t)[0]).max())

    start = float(np.abs(cycle[0]))
    assert late_amplitude(0.5) < 0.1 * 0.5 * start
    assert late_amplitude(1.5) > 2.0 * 1.5 * start


# --------------------------------------------------------------------------- the continuous column
# pipeline.analysis.pfluger_continuum solves the Euler-Bernoulli column itself; its own
# references: the classical cantilever frequency equation with tip mass (p = 0), the
# tabulated cantilever roots, Beck's 20.05 and the clamped-pinned Euler load.

from pipeline.analysis import pfluger_continuum  # noqa: E402

#: Roots B of 1 + cos B cosh B = 0 (the cantilever's frequencies, B^4 = Omega^2), as tabulated.
CANTILEVER_ROOTS = (1.8751, 4.6941, 7.8548)


@pytest.mark.parametrize("alpha", [0.0, 0.5, 3.0])
def test_continuum_unloaded_roots_solve_the_classical_tip_mass_equation(alpha):
    omega2 = pfluger_continuum.roots(0.0, alpha, 1e4)
    assert omega2.size == 3
    beta = omega2**0.25
    values = pfluger_continuum.cantilever_tip_mass_equation(beta, alpha)
    scale = np.cosh(beta) * (1 + alpha * beta)  # the size of the equation's terms
    assert np.all(np.abs(values) / scale < 1e-9)
    if alpha == 0.0:
        np.testing.assert_allclose(beta, CANTILEVER_ROOTS, atol=1e-4)


def test_continuum_gives_beck_and_the_clamped_pinned_limit():
    beck = pfluger_continuum.flutter_load(0.0)
    assert beck.p == pytest.approx(BECK, abs=0.005)  # Beck: 20.05 to the digits published
    assert beck.third > 10 * beck.omega2  # the merging pair is the lowest one
    heavy = pfluger_continuum.flutter_load(1e8)  # approaches like alpha^-1/2
    assert heavy.p == pytest.approx(CLAMPED_PINNED, rel=1e-4)


def test_continuum_load_is_where_the_two_lowest_frequencies_merge():
    f = pfluger_continuum.flutter_load(0.6)
    cut = math.sqrt(f.third * f.omega2)
    below = pfluger_continuum.roots(f.p * (1 - 1e-3), 0.6, cut)
    above = pfluger_continuum.roots(f.p * (1 + 1e-3), 0.6, cut)
    assert below.size == 2 and above.size == 0
    assert below[0] < f.omega2 < below[1]


@pytest.mark.slow  # 6 s in a cold CI run
def test_chain_limit_agrees_with_the_continuum_on_both_sides_of_the_dip():
    # N = 5, 10, 20 only (fast); verify pfluger does N = 5..40 at five alphas.
    alphas = [0.3, 1.0]
    curve = pfluger.pfluger_curve(alphas, (5, 10, 20))
    for alpha, limit in zip(alphas, curve.limit, strict=True):
        assert limit == pytest.approx(pfluger_continuum.flutter_load(alpha).p, rel=5e-3)


def test_continuum_refuses_a_negative_tip_mass():
    with pytest.raises(ValueError, match="alpha"):
        pfluger_continuum.flutter_load(-1.0)


# --------------------------------------------------------------------------- the command


def test_pfluger_command_prints_loads_limits_and_the_continuum_as_json(capsys):
    import json

    from pipeline.cli_pfluger import main

    assert main(["--alpha", "0", "0.25", "10", "--n-links", "2", "3", "5", "--continuum", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["n_links"] == [2, 3, 5] and report["tip_mass"] == [0.0, 0.25, 10.0]
    for j, alpha in enumerate(report["tip_mass"]):
        assert report["p"][0][j] == pytest.approx(two_link_load(alpha), rel=1e-9)
    assert [c["p"] for c in report["continuum"]][0] == pytest.approx(BECK, abs=0.005)
    assert all(v is not None for v in report["limit"]) and all(e > 0 for e in report["error"])


def test_pfluger_command_table_and_lyapunov(capsys):
    from pipeline.cli_pfluger import main

    assert main(["--alpha", "0.25", "--n-links", "2"]) == 0
    out = capsys.readouterr().out
    assert "8.00000" in out  # Kirillov's minimum of the two-link chain, 8 at alpha = 1/4
    assert main(["lyapunov", "--n-links", "2", "--alpha", "10", "--tip-inertia", "0", "--ratio", "100"]) == 0
    assert "subcritical" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--n-links", "1"], "--n-links 1; allowed: integers 2..40"),
        (["--alpha", "-1"], "--alpha -1; allowed:"),
        (["--alpha", "nan"], "--alpha nan; allowed:"),
        (["lyapunov", "--angle", "3"], "--angle: not used by `pfluger lyapunov`; allowed with: umbrella"),
        (["umbrella", "--ratio", "3"], "--ratio: not used by `pfluger umbrella`"),
        (["figures"], "--figures-dir DIR is required"),
        (["--n-links", "5", "5"], "--n-links 5 5; allowed: different numbers of links"),
        (["umbrella", "--n-links", "5"], "umbrella: --n-links needs two N or more"),
        (["curve", "--out", "x.txt"], "--out"),
        (["bogus"], "invalid choice"),
    ],
)
def test_pfluger_command_refuses_bad_input_in_one_line(argv, words, capsys):
    from pipeline.cli_pfluger import main

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1 and "Traceback" not in err


# --------------------------------------------------------------------------- the figures' settings file


def test_shipped_pfluger_config_is_the_package_defaults():
    from pathlib import Path

    from pipeline.study.pfluger_config import defaults, load_settings

    assert load_settings(Path(__file__).parent.parent / "configs" / "pfluger.yaml") == defaults()


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("curve: {tip_mass: [-1.0]}", "curve.tip_mass[0]: -1 is out of range"),
        ("curve: {n_links: [1, 5]}", "curve.n_links[0]: got 1"),
        ("umbrella: {n_links: [5, 5]}", "umbrella.n_links: got [5, 5]"),
        ("curve: {tip_mas: [1.0]}", "curve.tip_mas: unknown key"),
        ("umbrella: {angles: [91]}", "umbrella.angles[0]: 91 is out of range"),
        ("sign_map: {n_links: [10]}", "sign_map.n_links: got [10]"),
        ("sign_map: {ratio: []}", "sign_map.ratio: must be a non-empty list"),
        ("bogus: {}", "bogus: unknown section"),
        ("curve: [", "<file>: invalid YAML"),
    ],
)
def test_bad_pfluger_config_is_one_line_naming_file_and_key(tmp_path, capsys, text, key):
    from pipeline.cli_pfluger import main

    path = tmp_path / "p.yaml"
    path.write_text(text + "\n")
    assert main(["figures", "--config", str(path), "--figures-dir", str(tmp_path / "figs")]) == 2
    err = capsys.readouterr().err
    assert f"{path}: {key}" in err and "; allowed: " in err and err.count("\n") == 1
    assert not (tmp_path / "figs" / "pfluger.png").exists()
