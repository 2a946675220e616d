"""The exact candidate breakpoints of the load search (linear._candidate_loads_of):
the bialternate constructions against eigenvalues of random matrices, the narrow
stable window the plain scan missed and the heavily damped restabilisation against
independent references (a hand-built chain and a dense eigenvalue scan; closed forms),
a degenerate (identically singular) pencil, and a property: every stable interval
found agrees with a dense independent eigenvalue scan."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment

from pipeline.analysis.linear import (
    CANDIDATES,
    SEARCH,
    _candidate_loads,
    _candidate_loads_of,
    _pencil_roots,
    bialternate_product,
    bialternate_sum,
    default_lam_max,
    eigenvalues,
    first_order,
    stability_window,
    stable_intervals,
)
from pipeline.models import get_model

ZIEGLER = get_model("ziegler", "cubic")
CHAIN3 = get_model("chain", "cubic", 3)


def _mismatch(got: np.ndarray, want: np.ndarray) -> float:
    """Largest distance of the best one-to-one matching of two multisets of complex numbers."""
    distance = np.abs(got[:, None] - want[None, :])
    rows, cols = linear_sum_assignment(distance)
    return float(distance[rows, cols].max())


# ------------------------------------------------------------------ the constructions


@pytest.mark.parametrize("m", [2, 3, 6])
def test_bialternate_sum_has_the_pairwise_sums(m):
    a = np.random.default_rng(m).standard_normal((m, m))
    s = np.linalg.eigvals(a)
    i, j = np.triu_indices(m, 1)
    got = np.linalg.eigvals(bialternate_sum(a))
    assert got.shape == (m * (m - 1) // 2,)
    assert _mismatch(got, s[i] + s[j]) < 1e-12 * (1 + np.abs(s).max())


@pytest.mark.parametrize("m", [2, 3, 5])
def test_krein_matrix_has_the_squared_differences(m):
    """(2 W (.) I)^2 - 4 W (.) W: eigenvalues (x_i - x_j)^2; W (.) W alone: x_i x_j."""
    w = np.random.default_rng(10 + m).standard_normal((m, m))
    x = np.linalg.eigvals(w)
    i, j = np.triu_indices(m, 1)
    two_sum = bialternate_sum(w)
    scale = (1 + np.abs(x).max()) ** 2
    assert _mismatch(np.linalg.eigvals(bialternate_product(w, w)), x[i] * x[j]) < 1e-12 * scale
    krein = two_sum @ two_sum - 4.0 * bialternate_product(w, w)
    assert _mismatch(np.linalg.eigvals(krein), (x[i] - x[j]) ** 2) < 1e-12 * scale


def test_bialternate_product_is_bilinear_and_symmetric():
    """What the quadratic Krein pencil relies on: (W0 + t W1) (.) (W0 + t W1) =
    W0 (.) W0 + 2 t W0 (.) W1 + t^2 W1 (.) W1."""
    rng = np.random.default_rng(4)
    w0, w1, t = rng.standard_normal((4, 4)), rng.standard_normal((4, 4)), 0.37
    w = w0 + t * w1
    expanded = bialternate_product(w0, w0) + 2 * t * bialternate_product(w0, w1) + t**2 * bialternate_product(w1, w1)
    np.testing.assert_allclose(bialternate_product(w, w), expanded, atol=1e-13)
    np.testing.assert_allclose(bialternate_product(w0, w1), bialternate_product(w1, w0), atol=1e-15)


def test_pencil_roots_are_the_real_roots_in_the_unit_interval():
    """det(a - t b) = 3 (1 - 4 t)(2 - 5 t)(t^2 + 1): b singular in one row (an infinite
    root), the complex pair dropped; 0.25 and 0.4 remain."""
    a = np.diag([1.0, 2.0, 3.0])
    b = np.diag([4.0, 5.0, 0.0])
    rotation = np.array([[0.0, -1.0], [1.0, 0.0]])  # det(R - t I) = t^2 + 1: roots +-i
    a2 = np.zeros((5, 5))
    b2 = np.zeros((5, 5))
    a2[:3, :3], b2[:3, :3] = a, b
    a2[3:, 3:], b2[3:, 3:] = rotation, np.eye(2)
    roots = _pencil_roots(a2[None], b2[None])[0]
    np.testing.assert_allclose(np.sort(roots[~np.isnan(roots)]), [0.25, 0.4], rtol=1e-14)


def test_degenerate_pencil_keeps_the_det_s_root():
    """A partially damped system: a damped oscillator and a decoupled undamped one
    (C = diag(1, 0), S = diag(1 - 2 t, 2)); +-i sqrt 2 for every load, so 2 A (.) I is
    singular identically: whatever QZ makes of it are only breakpoints (each is
    checked); the det S root t = 1/2 is the one static candidate."""
    mass = np.eye(2)[None]
    damping = np.diag([1.0, 0.0])[None]
    s0, s1 = np.diag([1.0, 2.0])[None], np.diag([-2.0, 0.0])[None]
    dof = 2
    a0 = first_order(mass, damping, s0)
    a1 = np.zeros_like(a0)
    a1[:, dof:, :dof] = -s1
    _pencil_roots(bialternate_sum(a0), -bialternate_sum(a1))  # no error, whatever it gives
    t, static = _candidate_loads_of(mass, damping, s0, s1)
    found = ~np.isnan(t[0]) & static[0]
    np.testing.assert_allclose(t[0][found], [0.5], rtol=1e-14)


class _NotAffine:
    """ZIEGLER with 1e-3 lam^2 added to S_11: not affine in lam (delegates the rest)."""

    def __getattr__(self, name):
        return getattr(ZIEGLER, name)

    def linear_matrices(self, params):
        mass, damping, stiffness, potential = ZIEGLER.linear_matrices(params)
        stiffness = stiffness.copy()
        stiffness[:, 0, 0] += 1e-3 * params.lam**2
        return mass, damping, stiffness, potential


def test_candidates_need_an_affine_stiffness():
    """The affinity check at a third load: the affine model gets its det S root, the
    quadratic one no candidates (the scan alone; its window still found)."""
    base = ZIEGLER.batch(lam=0.0, mu=0.5, gamma=0.3)
    loads, static = _candidate_loads(ZIEGLER, base, 60.0)
    assert np.any(np.abs(loads[static] - (5.0 - 0.9 - 1.0 / 0.3)) < 1e-12)
    assert np.all(np.isnan(_candidate_loads(_NotAffine(), base, 60.0)[0]))
    window = stability_window(_NotAffine(), mu=0.5, gamma=0.3)
    assert 0.7 < window.lam_stable[0] < window.lam_cr[0] < 2.0


# ------------------------------------------------------------------ narrow windows


def _hand_built_chain3(lam: np.ndarray, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """M0, S(lam) (n, 3, 3) of the lumped 3-link chain from model.md (masses 2, 2, 1;
    unit springs; follower Q_j = lam sin(q_j - q_3); gravity -gamma diag of the masses
    above each joint: 5, 3, 1), independent of the generated code."""
    mass = np.array([[5.0, 3.0, 1.0], [3.0, 3.0, 1.0], [1.0, 1.0, 1.0]])
    springs = np.array([[2.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 1.0]])
    follower = np.array([[1.0, 0.0, -1.0], [0.0, 1.0, -1.0], [0.0, 0.0, 0.0]])
    stiffness = springs - gamma * np.diag([5.0, 3.0, 1.0]) - lam[:, None, None] * follower
    return np.broadcast_to(mass, stiffness.shape), stiffness


def test_narrow_stable_window_of_the_three_link_chain():
    """gamma 0.3, undamped: q = 0 is stable only on (0.69584, 0.70233), 0.0065 wide,
    less than the scan step (26.7 / 240 = 0.11). Reference: a 200,001-point dense scan
    of the hand-built chain's squared frequencies (stable: all real and positive)."""
    lam_max = default_lam_max(CHAIN3)
    lam = np.linspace(0.0, lam_max, 200_001)
    mass, stiffness = _hand_built_chain3(lam, 0.3)
    x = np.linalg.eigvals(np.linalg.solve(mass, stiffness))
    dense = np.all((np.abs(x.imag) <= 1e-9 * np.abs(x)) & (x.real > 0), axis=1)
    edges = lam[1:][dense[1:] != dense[:-1]]
    assert edges.size == 2 and not dense[0]  # exactly one stable interval
    step = lam[1] - lam[0]
    assert edges[1] - edges[0] < lam_max / (SEARCH["scan_points"] - 1)  # narrower than the scan step
    (found,) = stable_intervals(CHAIN3, mu=0.0, gamma=0.3)
    assert len(found) == 1
    np.testing.assert_allclose(found[0], edges - step / 2, atol=step)
    window = stability_window(CHAIN3, mu=0.0, gamma=0.3)
    assert (window.lam_stable[0], window.lam_cr[0]) == found[0]
    assert window.below[0] == "divergence" and window.kind[0] == "flutter"


GAMMA = 0.3
RESTABILISING = 5.0 - 3.0 * GAMMA - 1.0 / GAMMA  # det S = 0 of the two-bar (tests/test_linear.py)


def test_heavy_damping_restabilisation_is_exact():
    """det S = 1 - 5 gamma + 3 gamma^2 + gamma lam vanishes at 5 - 3 gamma - 1/gamma
    whatever the damping; at mu = 1e6 the eigenvalue through 0 is ~ 1e-6 det S, below
    the eigensolver's resolution, and the scan's bisection drifted to 0.766623."""
    window = stability_window(ZIEGLER, mu=np.array([1e6, 0.5]), gamma=GAMMA)
    np.testing.assert_allclose(window.lam_stable, RESTABILISING, rtol=0, atol=1e-10)
    assert list(window.below) == ["divergence"] * 2


def test_gravity_flutter_loads_still_hold():
    """The closed forms of tests/test_linear.py at gamma = 0.3 (Routh-Hurwitz H3 = 0 for
    mu > 0; the double root of the undamped quadratic in s^2), written out again."""

    def damped(mu):
        return (41 + 14 * mu**2 - 44 * GAMMA + 13 * GAMMA**2 - 35 * GAMMA * mu**2) / (7 * (4 - 3 * GAMMA))

    b = 28.0 - 16.0 * GAMMA
    c = (7.0 - 6.0 * GAMMA) ** 2 - 8.0 * (1.0 - 5.0 * GAMMA + 3.0 * GAMMA**2)
    undamped = (b - np.sqrt(b * b - 16.0 * c)) / 8.0
    window = stability_window(ZIEGLER, mu=np.array([0.5, 1.0, 0.0]), gamma=GAMMA)
    np.testing.assert_allclose(window.lam_cr, [damped(0.5), damped(1.0), undamped], rtol=1e-12)
    np.testing.assert_allclose(window.lam_cr, [1.3753456, 1.4963134, 1.8091288], atol=1e-7)


# ------------------------------------------------------------------ against a dense scan

DENSE_POINTS = 20_001


def _dense_stable(model, lam: np.ndarray, **fixed) -> np.ndarray:
    """Stability of q = 0 on the grid ``lam`` from numpy eigenvalues alone: undamped,
    every squared frequency of M0^-1 S real and positive; damped, every eigenvalue of
    the first-order matrix in the open left half-plane."""
    mass, damping, stiffness, _ = model.linear_matrices(model.batch(lam=lam, **fixed))
    if not np.any(damping):
        x = np.linalg.eigvals(np.linalg.solve(mass, stiffness))
        return np.all((np.abs(x.imag) <= 1e-9 * np.abs(x)) & (x.real > 0), axis=1)
    return np.linalg.eigvals(first_order(mass, damping, stiffness)).real.max(axis=1) < 0


def _agrees_with_dense_scan(model, **fixed) -> None:
    """Every dense grid point farther than one step from an end of a found interval
    has the stability the found intervals give it: intervals the scan sees are found
    (ends within a step), nothing found is contradicted by it."""
    lam_max = default_lam_max(model)
    lam = np.linspace(0.0, lam_max, DENSE_POINTS)
    step = lam[1] - lam[0]
    dense = _dense_stable(model, lam, **fixed)
    (found,) = stable_intervals(model, **fixed)
    claimed = np.zeros(lam.size, dtype=bool)
    ends = []
    for start, end in found:
        end = lam_max if np.isnan(end) else end
        claimed |= (lam >= start) & (lam < end)
        ends += [start, end]
    ends = np.array(ends)
    wrong = lam[claimed != dense]
    if wrong.size:
        assert ends.size, f"dense scan sees stability at {wrong[:5]}, nothing found ({fixed})"
        far = np.abs(wrong[:, None] - ends[None, :]).min(axis=1) > 1.01 * step
        assert not far.any(), f"found {found} disagrees with the dense scan at {wrong[far][:5]} ({fixed})"


FIXED = dict(
    mu=st.one_of(st.just(0.0), st.floats(0.02, 2.0)),
    kappa=st.floats(0.3, 3.0),
    beta=st.floats(0.0, 3.0),
    gamma=st.floats(0.0, 0.6),
    c=st.floats(0.5, 2.0),
)


@settings(max_examples=15, deadline=None)
@given(**FIXED)
def test_two_bar_intervals_agree_with_a_dense_scan(mu, kappa, beta, gamma, c):
    _agrees_with_dense_scan(ZIEGLER, mu=mu, kappa=kappa, beta=beta, gamma=gamma, c=c)


@settings(max_examples=12, deadline=None)
@given(**FIXED)
def test_three_link_intervals_agree_with_a_dense_scan(mu, kappa, beta, gamma, c):
    _agrees_with_dense_scan(CHAIN3, mu=mu, kappa=kappa, beta=beta, gamma=gamma, c=c)


def test_narrow_windows_of_random_chains_are_found():
    """Seeded random 3-link points near the narrow-window case (undamped, gravity):
    the dense scan's intervals are all found, however narrow."""
    rng = np.random.default_rng(45)
    for _ in range(6):
        _agrees_with_dense_scan(CHAIN3, mu=0.0, gamma=rng.uniform(0.25, 0.35), kappa=rng.uniform(0.8, 1.2))


def test_candidate_settings_are_data():
    assert CANDIDATES["max_dof"] >= 5  # the shipped 5-link chain study is covered
    assert 0 < CANDIDATES["window"] < 1e-9 and 0 < CANDIDATES["probe"] < 1


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(**FIXED, eta=st.one_of(st.just(0.0), st.floats(0.01, 1.0)), links=st.sampled_from([2, 3, 4]))
def test_chain_intervals_agree_with_a_dense_scan_many(mu, kappa, beta, gamma, c, eta, links):
    _agrees_with_dense_scan(get_model("chain", "cubic", links), mu=mu, kappa=kappa, beta=beta, gamma=gamma, c=c,
                            eta=eta)  # fmt: skip


# ------------------------------------------------- review findings (helper 50)


def test_an_undamped_restabilisation_is_below_a_divergence():
    """Two-bar, mu = 0, gamma = 0.5: q = 0 restabilises at 5 - 3 gamma - 1/gamma = 1.5
    (model.md); below it a squared frequency is negative (a real positive eigenvalue
    just below: checked here), so 'divergence', not the 'flutter' that the eigenvalues
    rounded onto the imaginary axis at the last ulp suggested."""
    window = stability_window(ZIEGLER, mu=0.0, gamma=0.5)
    assert window.lam_stable[0] == pytest.approx(1.5, rel=1e-12) and window.below[0] == "divergence"
    chain = stability_window(CHAIN3, mu=0.0, gamma=0.29)
    s = eigenvalues(CHAIN3, CHAIN3.batch(lam=chain.lam_stable[0] * (1 - 1e-3), mu=0.0, gamma=0.29))[0]
    top = s[np.argmax(s.real)]
    assert top.real > 0 and abs(top.imag) < 1e-12 and chain.below[0] == "divergence"


def test_the_stiffness_scale_does_not_hide_a_narrow_window():
    """c is a time scale: the 3-link window at gamma = 0.3 c, mu = 0 is the same at
    c = 1e6 as at c = 1 (the Krein pencil lost its roots from c ~ 1e5 when unscaled)."""
    (reference,) = stable_intervals(CHAIN3, mu=0.0, gamma=0.3)
    for c in (1e3, 1e6):
        (scaled,) = stable_intervals(CHAIN3, mu=0.0, c=c, gamma=0.3 * c)
        assert len(scaled) == len(reference) == 1
        assert scaled[0] == pytest.approx(reference[0], rel=1e-9)


def test_a_large_lam_max_keeps_the_hopf_candidates():
    """6-link cubic chain, mu = gamma = 0.02: the first stable window (0.110047,
    0.201621) (dense scan of the review) is found with lam_max = 1e5 as with the
    default (the degeneracy probe at lam ~ 0.4 lam_max discarded the Hopf pencil)."""
    chain6 = get_model("chain", "cubic", 6)
    (default,) = stable_intervals(chain6, mu=0.02, gamma=0.02)
    (wide,) = stable_intervals(chain6, 1e5, mu=0.02, gamma=0.02)
    assert default[0] == pytest.approx((0.110047, 0.201621), abs=2e-6)
    assert wide[0] == pytest.approx(default[0], rel=1e-9)


def test_heavy_damping_is_not_a_spurious_instability():
    """5-link cubic chain, mu = 11765.8 (review): eig of the first-order matrix
    (|A| ~ 7e4) put the slow eigenvalues (~ -1e-6) above 0 at 141 of 721 loads and a
    'divergence' at lam 6.86; by 40-digit mpmath every eigenvalue has Re s < 0 there,
    and QZ on the pencil, used for such points (HEAVY_DAMPING), keeps that sign."""
    import mpmath

    from pipeline.analysis.linear import critical_load

    chain5 = get_model("chain", "cubic", 5)
    fixed = dict(mu=11765.8, kappa=0.122305, tip_mass=1.0, beta=2.0, c=0.230718)
    lam = np.array([6.86, 7.0, 9.6])
    mass, damping, stiffness, _ = chain5.linear_matrices(
        chain5.batch(lam=lam, **{k: np.full(lam.size, v) for k, v in fixed.items()})
    )
    ours = eigenvalues(chain5, chain5.batch(lam=lam, **{k: np.full(lam.size, v) for k, v in fixed.items()}))
    mpmath.mp.dps = 40
    for k in range(lam.size):
        a = mpmath.matrix(first_order(mass[k : k + 1], damping[k : k + 1], stiffness[k : k + 1])[0].tolist())
        exact = np.array([complex(v) for v in mpmath.eig(a, left=False, right=False)])
        slowest = exact[np.argmax(exact.real)]
        assert slowest.real < 0
        assert ours[k].real.max() < 0  # QZ's own error here is ~3e-7 of the 1e-6: the sign is what stability needs
    lam_cr, kind = critical_load(chain5, **fixed)
    assert np.isnan(lam_cr[0]) and kind[0] == "none"


def test_damping_below_float64_resolution_is_unresolved_not_noise():
    """Two-bar: mu 1e-12 gave lam_cr 1.464333 and mu 1e-20 0.1072 with 'flutter'
    (hostile 53; the answer is 41/28 + mu^2 / 2, model.md): below RESOLVED_DAMPING the
    point is 'unresolved' with NaN loads, and stable_intervals refuses it; at mu 1e-9
    the load is still 41/28 to 1e-7."""
    from pipeline.analysis.linear import ParameterError, critical_load

    lam_cr, kind = critical_load(ZIEGLER, mu=np.array([1e-300, 1e-20, 1e-12, 1e-9, 0.0]))
    assert list(kind[:3]) == ["unresolved"] * 3 and np.isnan(lam_cr[:3]).all()
    assert lam_cr[3] == pytest.approx(41 / 28, rel=1e-7) and kind[3] == "flutter"
    assert lam_cr[4] == pytest.approx(3.5 - np.sqrt(2), rel=1e-12)
    with pytest.raises(ParameterError, match="below what float64 eigenvalues resolve"):
        stable_intervals(ZIEGLER, mu=1e-20)
