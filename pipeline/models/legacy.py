"""Equations of motion of the two-bar follower-force column (Ziegler's pendulum).

The model is stated in ``shared/model.md``; everything here is divided by m L^2, so
the equations read

    M(q) q'' + h(q, q') + mu D q' + c K q - gamma G g(q) = lam c f(q)

with the generalised coordinates q1, q2 the bar angles (rad) from the vertical.
Two variants share one code path and differ only in four scalar functions of the
relative angle d = q1 - q2 (and of q for gravity), given as data in ``MODELS``:

* ``exact``: the trigonometric Lagrangian model;
* ``cubic``: the paper's eq. 13, the third-order Maclaurin truncation.

All functions are pure array code: parameters may be scalars or arrays of N values
(one per trajectory) and the state is struct-of-arrays (q1, q2, v1, v2 each of
shape (N,)), stacked as the rows of a (4, N) float64 array ``y``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields

import numpy as np

ArrayLike = float | np.ndarray

#: Names of the model parameters, in the order used throughout (tables, configs).
PARAMETER_NAMES: tuple[str, ...] = ("lam", "mu", "c", "kappa", "beta", "gamma")
#: Names of the initial values of the state rows q1, q2, v1, v2.
INITIAL_NAMES: tuple[str, ...] = ("q1_0", "q2_0", "v1_0", "v2_0")
#: The paper's case (m = L = k = 1, k1 = k2, mu1 = mu2, no gravity) for every parameter.
PAPER_PARAMETERS: dict[str, float] = {
    "lam": 1.0,
    "mu": 0.1,
    "c": 1.0,
    "kappa": 1.0,
    "beta": 1.0,
    "gamma": 0.0,
}
#: The paper's initial state: both bars 0.01 rad off the vertical, at rest.
PAPER_INITIAL: dict[str, float] = {"q1_0": 0.01, "q2_0": 0.01, "v1_0": 0.0, "v2_0": 0.0}


@dataclass(frozen=True)
class ModelTerms:
    """The four functions that distinguish the exact model from the cubic one.

    coupling(d)   off-diagonal mass-matrix entry m12 (cos d, or 1 - d^2/2)
    gyroscopic(d) coefficient of the centripetal terms h = (s q2'^2, -s q1'^2)
    follower(d)   first component of the follower-force vector f = (f1, 0)
    gravity(q)    the vector g(q), applied per bar angle
    """

    name: str
    coupling: Callable[[np.ndarray], np.ndarray]
    gyroscopic: Callable[[np.ndarray], np.ndarray]
    follower: Callable[[np.ndarray], np.ndarray]
    gravity: Callable[[np.ndarray], np.ndarray]


def _identity(x: np.ndarray) -> np.ndarray:
    return x


MODELS: dict[str, ModelTerms] = {
    "exact": ModelTerms("exact", np.cos, np.sin, np.sin, np.sin),
    "cubic": ModelTerms(
        "cubic",
        coupling=lambda d: 1.0 - 0.5 * d * d,
        gyroscopic=_identity,
        follower=lambda d: d - d * d * d / 6.0,
        gravity=_identity,
    ),
}


@dataclass(frozen=True)
class Parameters:
    """A batch of parameter sets, one float64 array of shape (N,) per parameter.

    lam    follower load F L / k1 (dimensionless)
    mu     damping mu1 / (m L^2) (1/s)
    c      stiffness k1 / (m L^2) (1/s^2)
    kappa  stiffness ratio k2 / k1
    beta   damping ratio mu2 / mu1
    gamma  gravity g / L (1/s^2)
    """

    lam: np.ndarray
    mu: np.ndarray
    c: np.ndarray
    kappa: np.ndarray
    beta: np.ndarray
    gamma: np.ndarray

    @classmethod
    def batch(cls, n: int | None = None, **values: ArrayLike) -> Parameters:
        """Broadcast scalars and arrays to one common length N.

        Missing parameters take the paper's values (``PAPER_PARAMETERS``). ``n``
        forces the length when every value is a scalar.
        """
        unknown = set(values) - set(PARAMETER_NAMES)
        if unknown:
            raise TypeError(f"unknown parameter(s) {sorted(unknown)}; allowed: {PARAMETER_NAMES}")
        merged = {name: values.get(name, PAPER_PARAMETERS[name]) for name in PARAMETER_NAMES}
        arrays = [np.asarray(merged[name], dtype=np.float64) for name in PARAMETER_NAMES]
        shape = np.broadcast_shapes(*(a.shape for a in arrays), (n,) if n is not None else ())
        if len(shape) > 1:
            raise ValueError(f"parameters must be scalars or 1-d arrays, got shape {shape}")
        shape = shape or (1,)
        # Copies, never views: the frozen batch must not change when the caller's
        # arrays do.
        return cls(*(np.array(np.broadcast_to(a, shape), dtype=np.float64, order="C") for a in arrays))

    def __len__(self) -> int:
        return self.lam.shape[0]

    def take(self, index: np.ndarray | slice) -> Parameters:
        """The sub-batch at ``index`` (a boolean mask, integer array or slice)."""
        return Parameters(*(np.ascontiguousarray(getattr(self, f.name)[index]) for f in fields(self)))

    def arrays(self) -> tuple[np.ndarray, ...]:
        """(lam, mu, c, kappa, beta, gamma), in PARAMETER_NAMES order."""
        return tuple(getattr(self, name) for name in PARAMETER_NAMES)

    def as_dict(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in PARAMETER_NAMES}


def initial_state(n: int, q1_0: ArrayLike, q2_0: ArrayLike, v1_0: ArrayLike = 0.0, v2_0: ArrayLike = 0.0) -> np.ndarray:
    """The (4, n) float64 state array [q1, q2, v1, v2] (rad, rad, rad/s, rad/s)."""
    y = np.empty((4, n), dtype=np.float64)
    for row, value in enumerate((q1_0, q2_0, v1_0, v2_0)):
        y[row] = value
    return y


def accelerations(model: ModelTerms, params: Parameters, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angular accelerations (q1'', q2'') in rad/s^2 for the states in ``y``.

    The 2x2 mass matrix [[3, m12], [m12, 1]] is inverted in closed form
    (det = 3 - m12^2), so no linear solver runs per trajectory.
    """
    q1, q2, v1, v2 = y
    d = q1 - q2
    m12 = model.coupling(d)
    s = model.gyroscopic(d)
    lam, mu, c, kappa, beta, gamma = params.arrays()
    relative_rate = v1 - v2
    # Generalised forces per unit m L^2 moved to the right-hand side.
    r1 = (
        lam * c * model.follower(d)
        - s * v2 * v2
        - mu * (v1 + beta * relative_rate)
        - c * (q1 + kappa * d)
        + 3.0 * gamma * model.gravity(q1)
    )
    r2 = s * v1 * v1 + mu * beta * relative_rate + c * kappa * d + gamma * model.gravity(q2)
    det = 3.0 - m12 * m12
    return (r1 - m12 * r2) / det, (3.0 * r2 - m12 * r1) / det


def derivative(model: ModelTerms, params: Parameters, y: np.ndarray) -> np.ndarray:
    """dy/dt for the first-order system y = [q1, q2, v1, v2]; shape (4, N)."""
    a1, a2 = accelerations(model, params, y)
    return np.stack([y[2], y[3], a1, a2])


def cubic_energy(params: Parameters, y: np.ndarray) -> np.ndarray:
    """H = T10 + U of model.md (per unit m L^2), conserved by the cubic model when
    mu = lam = gamma = 0. Units: 1/s^2 (energy over m L^2)."""
    q1, q2, v1, v2 = y
    d = q1 - q2
    kinetic = 0.5 * (3.0 * v1 * v1 + v2 * v2 + 2.0 * (1.0 - 0.5 * d * d) * v1 * v2)
    strain = 0.5 * params.c * (q1 * q1 + params.kappa * d * d)
    return kinetic + strain


def exact_energy(params: Parameters, y: np.ndarray) -> np.ndarray:
    """Kinetic plus strain plus gravity energy of the exact model (per unit m L^2),
    conserved when mu = lam = 0."""
    q1, q2, v1, v2 = y
    d = q1 - q2
    kinetic = 0.5 * (3.0 * v1 * v1 + v2 * v2 + 2.0 * np.cos(d) * v1 * v2)
    strain = 0.5 * params.c * (q1 * q1 + params.kappa * d * d)
    gravity = params.gamma * (3.0 * np.cos(q1) + np.cos(q2))
    return kinetic + strain + gravity
