"""From Ziegler to Beck: the flutter load of the lumped follower chain as N grows.

The ``chain`` model of N links with its defaults is the uniform column lumped into
N rigid links (model.md), so its load p = F L^2 / EI = N^2 lam tends to that of
Beck's column, p = 20.05 (Beck 1952; 20.0509 to the digits quoted here), as
N -> infinity. Here, from the eigenvalues (``pipeline.analysis.linear``):

* ``undamped_loads``: p_N = N^2 lam_N at mu = eta = 0 (the Krein collision of the
  two lowest frequencies); the exact and cubic variants share the linearisation, so
  the exact one is used;
* ``vanishing_damping_loads``: p_0(N), the flutter load as equal joint dampers
  (beta = 1, mu -> 0, eta = 0) vanish: Ziegler's paradox for Beck's column;
* ``extrapolate``: the limit N -> infinity by Richardson (Neville) extrapolation
  in h = 1/N, with an error estimate (the change of the last step). The error of
  p_N is a full power series in 1/N starting at 1/N (``expansion_fit``,
  ``observed_orders``: p_N ~ p (1 - 1/N - ...) for the undamped load), so the
  extrapolation is polynomial in 1/N, not in 1/N^2.

N = 1 has no critical load (on one link the follower force does no work): NaN,
left out of the extrapolation. The chain's linearisation is derived symbolically
once per N and cached on disk (``pipeline.models.codecache``); cold, that costs
about 1 s at N = 10, 4 s at N = 20 and 26 s at N = 40, warm about 10 ms.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.analysis.linear import critical_load, vanishing_damping_estimate
from pipeline.models import get_model

#: Beck's critical load of the uniform cantilever under a tip follower force, EI / L^2.
BECK_LOAD = 20.0509
#: The N of the convergence table.
TABLE_N: tuple[int, ...] = (1, 2, 3, 5, 10, 20, 40)
#: The N of the extrapolation (doubling: the error estimate compares like with like).
EXTRAPOLATION_N: tuple[int, ...] = (5, 10, 20, 40)
#: Variant used (both share the linearisation at q = 0).
VARIANT = "exact"


@dataclass(frozen=True)
class Loads:
    """Critical loads of the chain per number of links.

    n_links  N
    lam      lam_N = F l / k (NaN where there is none)
    p        p_N = N^2 lam_N = F L^2 / EI
    kind     'flutter', 'divergence' or 'none' per N
    error    estimated error of p_N itself (vanishing damping: of its Richardson limit
             in the damping; 0 for the undamped load, exact to rounding)
    seconds  wall time per N (derivation when not cached, plus the eigenvalue search)
    """

    n_links: tuple[int, ...]
    lam: tuple[float, ...]
    p: tuple[float, ...]
    kind: tuple[str, ...]
    error: tuple[float, ...]
    seconds: tuple[float, ...]

    def to_dict(self) -> dict:
        return {
            "n_links": list(self.n_links),
            "lam": [_plain(v) for v in self.lam],
            "p": [_plain(v) for v in self.p],
            "kind": list(self.kind),
            "error": [_plain(v) for v in self.error],
            "seconds": [round(v, 4) for v in self.seconds],
        }


def _plain(value: float) -> float | None:
    return None if not math.isfinite(value) else float(value)


def _check(n_links_list: Sequence[int]) -> tuple[int, ...]:
    out = tuple(int(n) for n in n_links_list)
    if not out:
        raise ValueError("give at least one number of links")
    return out


def undamped_loads(n_links_list: Sequence[int], **fixed: float) -> Loads:
    """p_N = N^2 lam_N without damping (mu = eta = 0), for every N of the list;
    ``fixed``: other chain parameters (defaults: the uniform column)."""
    values = {"mu": 0.0, "eta": 0.0, **fixed}
    rows = []
    for n in _check(n_links_list):
        start = time.perf_counter()
        lam, kind = critical_load(get_model("chain", VARIANT, n), **values)
        rows.append((n, float(lam[0]), n * n * float(lam[0]), str(kind[0]), 0.0, time.perf_counter() - start))
    return Loads(*map(tuple, zip(*rows, strict=True)))


def vanishing_damping_loads(n_links_list: Sequence[int], **fixed: float) -> Loads:
    """p_0(N) = N^2 lim_{s -> 0} lam_cr(mu = s, eta = 0) with equal dampers at every
    joint (beta = 1 by default), for every N; ``fixed`` as for ``undamped_loads``
    (mu, eta give the damping direction, see ``linear.vanishing_damping_estimate``)."""
    values = {"mu": 1.0, "eta": 0.0, "beta": 1.0, **fixed}
    rows = []
    for n in _check(n_links_list):
        start = time.perf_counter()
        model = get_model("chain", VARIANT, n)
        lam, error = vanishing_damping_estimate(model, **values)
        lam0, err = float(lam[0]), float(error[0])
        kind = "flutter" if math.isfinite(lam0) else "none"
        rows.append((n, lam0, n * n * lam0, kind, n * n * err, time.perf_counter() - start))
    return Loads(*map(tuple, zip(*rows, strict=True)))


@dataclass(frozen=True)
class Extrapolation:
    """The limit N -> infinity of p_N.

    limit        the Richardson (Neville) extrapolation to 1/N = 0 through all points
    error        |limit - the extrapolation through all points but the smallest N|
    table        the diagonal of the Neville table: p at the largest N, then the
                 extrapolations of degree 1, 2, ... in 1/N
    n_links      the N used (finite p_N only)
    """

    limit: float
    error: float
    table: tuple[float, ...]
    n_links: tuple[int, ...]

    def to_dict(self) -> dict:
        return {"limit": self.limit, "error": self.error, "table": list(self.table), "n_links": list(self.n_links)}


def extrapolate(n_links: Sequence[int], p: Sequence[float]) -> Extrapolation:
    """Polynomial extrapolation of p_N in h = 1/N to h = 0 (Neville), from the
    finite p_N; the error estimate is the change of the last step."""
    pairs = sorted((int(n), float(v)) for n, v in zip(n_links, p, strict=True) if math.isfinite(v))
    if len(pairs) < 2:
        raise ValueError("the extrapolation needs at least two finite loads")
    h = np.array([1.0 / n for n, _ in pairs])
    column = [v for _, v in pairs]
    diagonal = [column[-1]]
    for m in range(1, len(pairs)):
        column = [(h[i] * column[i + 1] - h[i + m] * column[i]) / (h[i] - h[i + m]) for i in range(len(column) - 1)]
        diagonal.append(column[-1])
    return Extrapolation(
        limit=float(diagonal[-1]),
        error=float(abs(diagonal[-1] - diagonal[-2])),
        table=tuple(float(v) for v in diagonal),
        n_links=tuple(n for n, _ in pairs),
    )


def expansion_fit(n_links: Sequence[int], p: Sequence[float], orders: Sequence[int] = (1, 2, 3, 4)) -> dict:
    """Least-squares fit p_N = p + sum_k a_k N^-k over the given ``orders``: the
    coefficients (p first) and the largest residual, to read off which powers of
    1/N the error has."""
    n = np.array([k for k, v in zip(n_links, p, strict=True) if math.isfinite(v)], dtype=np.float64)
    y = np.array([v for v in p if math.isfinite(v)], dtype=np.float64)
    if n.size <= len(orders):
        raise ValueError(f"the fit of {len(orders) + 1} coefficients needs more than {len(orders)} loads")
    design = np.column_stack([np.ones_like(n)] + [n ** (-float(k)) for k in orders])
    coefficients, *_ = np.linalg.lstsq(design, y, rcond=None)
    return {
        "orders": list(orders),
        "limit": float(coefficients[0]),
        "coefficients": [float(c) for c in coefficients[1:]],
        "max_residual": float(np.abs(design @ coefficients - y).max()),
    }


def observed_orders(n_links: Sequence[int], p: Sequence[float]) -> list[dict]:
    """The observed convergence order log2((p_N - p_{N/2}) / (p_{2N} - p_N)) for
    every doubling triple N/2, N, 2N in the data (1 for an error ~ 1/N)."""
    values = {int(n): float(v) for n, v in zip(n_links, p, strict=True) if math.isfinite(v)}
    out = []
    for n in sorted(values):
        if n % 2 == 0 and n // 2 in values and 2 * n in values:
            ratio = (values[n] - values[n // 2]) / (values[2 * n] - values[n])
            out.append({"n_links": [n // 2, n, 2 * n], "order": float(math.log2(ratio)) if ratio > 0 else math.nan})
    return out


def _expansions(n_links: Sequence[int], p: Sequence[float]) -> dict:
    """Fits of p_N with and without the 1/N term (as many terms as the data allow,
    at most four), over the finite loads of N >= 2."""
    data = [(n, v) for n, v in zip(n_links, p, strict=True) if n >= 2 and math.isfinite(v)]
    terms = min(4, len(data) - 2)
    if terms < 1:
        return {}
    ns, ps = [n for n, _ in data], [v for _, v in data]
    return {
        "with_1/N": expansion_fit(ns, ps, orders=tuple(range(1, terms + 1))),
        "without_1/N": expansion_fit(ns, ps, orders=tuple(range(2, terms + 2))),
    }


def beck_study(table_n: Sequence[int] = TABLE_N, extrapolation_n: Sequence[int] = EXTRAPOLATION_N) -> dict:
    """The convergence study: the undamped and vanishing-damping loads for the
    table's N (and the extrapolation's), both limits with their error estimates,
    their ratio, the observed orders, and the relative error against Beck's value."""
    every = sorted(set(table_n) | set(extrapolation_n))
    undamped = undamped_loads(every)
    damped = vanishing_damping_loads(every)

    def pick(loads: Loads, chosen: Sequence[int]) -> tuple[list[int], list[float]]:
        index = [loads.n_links.index(n) for n in chosen]
        return [loads.n_links[i] for i in index], [loads.p[i] for i in index]

    u_limit = extrapolate(*pick(undamped, extrapolation_n))
    d_limit = extrapolate(*pick(damped, extrapolation_n))
    ratio = d_limit.limit / u_limit.limit
    ratio_error = ratio * (d_limit.error / d_limit.limit + u_limit.error / u_limit.limit)
    return {
        "undamped": undamped.to_dict(),
        "vanishing_damping": damped.to_dict(),
        "ratio_by_n": [
            _plain(d / u) if math.isfinite(u) and u else None for u, d in zip(undamped.p, damped.p, strict=True)
        ],  # fmt: skip
        "limits": {
            "undamped": u_limit.to_dict(),
            "vanishing_damping": d_limit.to_dict(),
            "ratio": ratio,
            "ratio_error": ratio_error,
        },
        "observed_orders": {
            "undamped": observed_orders(*pick(undamped, every)),
            "vanishing_damping": observed_orders(*pick(damped, every)),
        },
        "expansion": _expansions(*pick(undamped, every)),
        "beck": BECK_LOAD,
        "relative_error_undamped": abs(u_limit.limit - BECK_LOAD) / BECK_LOAD,
    }
