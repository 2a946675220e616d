"""Butcher tableaux as data, each checking its own invariants.

Only the classical fourth-order Runge-Kutta method is used by the sweep kernel (the
paper's method); the tableau is data so that the stepping arithmetic in
``pipeline.engines.numpy_engine`` is written once, free of coefficients.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ButcherTableau:
    """An explicit Runge-Kutta method: y_{n+1} = y_n + dt * sum_i b_i k_i with
    k_i = f(t_n + c_i dt, y_n + dt * sum_{j<i} a_ij k_j).

    ``a`` is given as its rows below the diagonal: ``a[i]`` has i entries.
    """

    name: str
    order: int
    a: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]
    c: tuple[float, ...]

    def __post_init__(self) -> None:
        stages = len(self.b)
        if len(self.c) != stages or len(self.a) != stages:
            raise ValueError(f"{self.name}: a, b and c must all have {stages} stages")
        for i, row in enumerate(self.a):
            if len(row) != i:
                raise ValueError(f"{self.name}: row {i} of a must have {i} entries (explicit method)")
            if not np.isclose(sum(row), self.c[i], rtol=0, atol=1e-15):
                raise ValueError(f"{self.name}: row {i} of a must sum to c[{i}] = {self.c[i]}")
        if not np.isclose(sum(self.b), 1.0, rtol=0, atol=1e-15):
            raise ValueError(f"{self.name}: the weights b must sum to 1")

    @property
    def stages(self) -> int:
        return len(self.b)


#: Kutta's classical fourth-order method (1901).
RK4 = ButcherTableau(
    name="rk4",
    order=4,
    a=((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
    b=(1 / 6, 1 / 3, 1 / 3, 1 / 6),
    c=(0.0, 0.5, 0.5, 1.0),
)
