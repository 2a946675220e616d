"""The package's labels against the DOP853 reference in the parameter regions that
``tests/test_labels_reference.py`` never samples: gravity, air damping, tip mass and
inertia, and the cubic chain (the lead's ad-hoc check of the last session, 71/71,
made a seeded test).

What the other label tests cover: ``test_labels_reference.py`` runs the two-bar
column (cubic, exact) only at gamma = 0 (its random grid draws lam, mu and, for a
few points, c, kappa, beta; the issue-13 rows are at gamma = 0 too) and the 3-link
*exact* chain only with joint damping mu (eta = tip_mass = tip_inertia = gamma = 0);
its only other chain is issue 12's two-link exact chain at five cells of one fixed
parameter set (mu 0.0057, eta 0.0177, tip mass 10). ``test_simulate.py`` runs three
hand-picked gravity points of the cubic column near its divergence boundary, without
the reference. So no test compares these regions with the reference:

* ``two-bar-damped``: the two-bar column, cubic and exact, with self-weight
  gamma in [0, 0.3] (up to past the unloaded buckling load, 0.232 at the default
  c = kappa = beta = 1) and c in [0.5, 3], kappa in [0.5, 2], beta in [0.3, 2]
  drawn; lam in [0.2, 4.5], mu in [0.02, 2]. Gravity is the new axis here: it adds
  the divergence boundary and the restabilising interval.
* ``two-bar-undamped``: the same with mu = 0 (neutral below the flutter load,
  flutter above it, flutter in a gravity-made unstable window at low lam): the
  reference's undamped rules 4a-4d under gravity.
* ``chain-damped``: the 3-link chain, exact and cubic, with joint damping
  mu in [0.05, 1] and air damping eta in [0, 0.3], a tip mass in [0, 2], a tip
  inertia in [0, 0.05] and gamma in [0, 0.1] (c = kappa = beta = 1): every term of
  the chain that its grid test leaves at 0, and the cubic chain at all. lam in
  [0.2, 2.5].
* ``chain-air``: the same chains with mu = 0 and only air damping eta in
  [0.02, 0.3]: damped (the reference's rules 3), though no joint is, a case
  nothing else runs (the lower end keeps the damping resolvable by
  ``stable_intervals``).

Rule of the draw: for each region and variant, one stream
``numpy.random.default_rng([SEED, region index, variant index])`` draws each
point's parameters in the order listed (uniform on the stated interval, rounded to
4 digits so a failure message reproduces the point; an interval [0, 0] fixes the
value at 0), until ``count`` points are kept or MAX_DRAWS are drawn. A point is
kept only away from the linear boundary (the lead's rule): |lam - e| > 0.1 e at
every finite end e > 0 of its stable intervals (``stable_intervals`` at its other
parameters), and, when damped (any of mu, eta > 0), its |spectral abscissa| >
1e-3 1/s (a growth or decay the run can resolve). Each region asserts that it kept
its ``count`` points, so the filter cannot empty the test silently.

Each kept point's pipeline label (the default study's solver and classifier on the
numpy engine, ``test_labels_reference.pipeline_labels``) must equal the reference's
(``test_labels_reference.reference``: DOP853 at rtol 1e-10 and its own event-based
rules). Expected labels come from the reference only. The counts (28 points) are
chosen for the budget: the whole file runs in about 75 s on one core (the
reference's long runs onto a chain's limit cycle dominate), so all of it is
``slow``. (Far above the stable interval, small air damping, the exact chain can
end ``undetermined`` in both at t_max after some 200 s per point: SEED avoids
those, they agreed where met.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import test_labels_reference as T
from reference.dop853_labels import is_damped

from pipeline.analysis.linear import spectral_abscissa, stable_intervals

pytestmark = pytest.mark.slow

#: Seed of every region's streams.
SEED = 3
#: Kept only when lam is at least this far (relative) from every end of a stable interval.
BOUNDARY_MARGIN = 0.1
#: ... and, damped, when |spectral abscissa| exceeds this (1/s).
ABSCISSA_MARGIN = 1e-3
#: Most points drawn per region and variant while looking for ``count`` kept ones.
MAX_DRAWS = 50
#: Digits of the drawn parameter values.
DIGITS = 4

#: Parameter intervals of the two-bar column, in draw order.
TWO_BAR = (("lam", 0.2, 4.5), ("mu", 0.02, 2.0), ("c", 0.5, 3.0), ("kappa", 0.5, 2.0), ("beta", 0.3, 2.0),
           ("gamma", 0.0, 0.3))  # fmt: skip
#: Parameter intervals of the 3-link chain, in draw order.
CHAIN = (("lam", 0.2, 2.5), ("mu", 0.05, 1.0), ("eta", 0.0, 0.3), ("tip_mass", 0.0, 2.0),
         ("tip_inertia", 0.0, 0.05), ("gamma", 0.0, 0.1))  # fmt: skip


def _with(ranges: tuple[tuple[str, float, float], ...], **changed: tuple[float, float]):
    """``ranges`` with the intervals of ``changed`` replaced (draw order kept)."""
    return tuple((name, *changed.get(name, (low, high))) for name, low, high in ranges)


@dataclass(frozen=True)
class Region:
    """A region of parameter space: the variants it runs, its intervals (draw
    order), and how many points per variant it keeps."""

    name: str
    variants: tuple[str, ...]
    ranges: tuple[tuple[str, float, float], ...]
    count: int


REGIONS = (
    Region("two-bar-damped", ("cubic", "exact"), TWO_BAR, 5),
    Region("two-bar-undamped", ("cubic", "exact"), _with(TWO_BAR, mu=(0.0, 0.0)), 3),
    Region("chain-damped", ("chain-exact", "chain-cubic"), CHAIN, 3),
    Region("chain-air", ("chain-exact", "chain-cubic"), _with(CHAIN, mu=(0.0, 0.0), eta=(0.02, 0.3)), 3),
)


def away_from_boundary(variant: str, point: dict[str, float]) -> bool:
    """The lead's rule (module docstring): lam BOUNDARY_MARGIN (relative) away from
    every finite positive end of the stable intervals, and a damped point's
    |spectral abscissa| above ABSCISSA_MARGIN."""
    model = T._model(variant)
    values = T._values(model, [point])
    lam = values.pop("lam")
    ends = [e for interval in stable_intervals(model, **values)[0] for e in interval if np.isfinite(e) and e > 0]
    if any(abs(lam[0] - e) <= BOUNDARY_MARGIN * e for e in ends):
        return False
    abscissa = abs(float(spectral_abscissa(model, model.batch(1, lam=lam, **values))[0]))
    return abscissa > ABSCISSA_MARGIN or not is_damped(model, point)


def region_points(region: Region, variant: str) -> list[dict[str, float]]:
    """The kept points of ``region`` for ``variant`` (the draw rule of the module
    docstring); fewer than ``count`` only when MAX_DRAWS ran out."""
    rng = np.random.default_rng([SEED, REGIONS.index(region), region.variants.index(variant)])
    kept: list[dict[str, float]] = []
    for _ in range(MAX_DRAWS):
        point = {name: round(float(rng.uniform(low, high)), DIGITS) for name, low, high in region.ranges}
        if away_from_boundary(variant, point):
            kept.append(point)
            if len(kept) == region.count:
                break
    return kept


@pytest.mark.parametrize(
    ("region", "variant"),
    [(region, variant) for region in REGIONS for variant in region.variants],
    ids=lambda x: x.name if isinstance(x, Region) else x,
)
def test_region_labels_agree_with_the_reference(region, variant):
    """Every kept point of the region gets the reference's label."""
    points = region_points(region, variant)
    assert len(points) == region.count, (
        f"{region.name} {variant}: only {len(points)} of {MAX_DRAWS} draws away from the boundary"
    )
    problems = []
    for point, label in zip(points, T.pipeline_labels(variant, points), strict=True):
        ref = T.reference(variant, point)
        if label != ref.label:
            problems.append(T._describe(variant, point, label, ref))
    assert not problems, f"{region.name}: {len(problems)} of {len(points)} disagree:\n" + "\n".join(problems)
