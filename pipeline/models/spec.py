"""What a model is: its parameters and its Lagrangian, stated once, as data.

A model declares its generalised coordinates, its parameters (names, units,
defaults, allowed ranges) and four things, everything divided by a reference
inertia (m L^2 for the two-bar column, m l^2 for the chain) so that time is in
seconds and the parameters carry their units:

    T(q, q')   kinetic energy
    V(q)       potential energy (springs, gravity)
    R(q, q')   Rayleigh dissipation function (viscous joints, air damping)
    Q(q)       non-conservative generalised forces (the follower thrust's virtual work)

Everything else (mass matrix, forcing, the cubic truncation, the linearisation, the
Hopf derivatives, the kernels) is derived from these by ``pipeline.models.derive``
and ``pipeline.models.codegen``; nothing downstream re-states the physics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # sympy is imported only where a model is derived (workers load generated code)
    import sympy

#: The name of the follower-load parameter in every model (the flutter load is sought in it).
LOAD = "lam"
#: The variants every model offers: its exact Lagrangian, and the third-order Taylor
#: truncation of its equations of motion about q = 0 (the paper's eq. 13 for the
#: two-bar column), which is itself Lagrangian with T and V truncated at fourth order.
VARIANTS: tuple[str, ...] = ("cubic", "exact")


#: Largest magnitude of any shipped model parameter (its unit as declared). Physical
#: values are of order 1 to 100; beyond about 1e6 the eigenvalues, time steps and
#: mass matrices of the models leave the range where float64 and RK4 are meaningful
#: (1e300 overflowed the step count; a tip mass of 1e300 made M0 singular), so a
#: larger value is refused by range, not met deep inside a run.
PARAMETER_LIMIT = 1e6


def bounds_in_words(
    lower: float | None, lower_inclusive: bool, upper: float | None, upper_inclusive: bool, unbounded: str
) -> str:
    """'a finite number >= 0 and <= 1e+06' (or ``unbounded`` without bounds): the one
    wording of a range, for the CLI and the config alike."""
    parts = []
    if lower is not None:
        parts.append(f"{'>=' if lower_inclusive else '>'} {lower:g}")
    if upper is not None:
        parts.append(f"{'<=' if upper_inclusive else '<'} {upper:g}")
    return f"a finite number {' and '.join(parts)}" if parts else unbounded


@dataclass(frozen=True)
class ParameterSpec:
    """One model parameter: ``name`` (as in configs and tables), a plot ``symbol``
    (matplotlib mathtext), ``unit`` ("" when dimensionless), ``default``, a one-line
    ``description`` and the allowed range: ``lower`` and ``upper`` (None: unbounded
    on that side; every value must be finite anyway), each inclusive or not."""

    name: str
    symbol: str
    unit: str
    default: float
    description: str
    lower: float | None = None
    lower_inclusive: bool = True
    #: A damping coefficient: "vanishing damping" scales all of a model's damping
    #: parameters to zero together, in the direction (ratios) the caller gives.
    damping: bool = False
    upper: float | None = None
    upper_inclusive: bool = True

    def allowed(self) -> str:
        """The allowed values in words, for error messages."""
        return bounds_in_words(self.lower, self.lower_inclusive, self.upper, self.upper_inclusive, "any finite number")

    def admits(self, value: float) -> bool:
        """Whether ``value`` lies in the allowed range (NaN and infinities never do)."""
        if not math.isfinite(value):
            return False
        if self.lower is not None and not (value >= self.lower if self.lower_inclusive else value > self.lower):
            return False
        return self.upper is None or (value <= self.upper if self.upper_inclusive else value < self.upper)


@dataclass(frozen=True)
class Lagrangian:
    """The symbolic statement of a model: coordinates q_i (rad) and velocities v_i =
    q_i' (rad/s) as sympy symbols, the parameter symbols by name, and the energies.

    ``forces`` holds one generalised force per coordinate. All expressions may use
    only these symbols.
    """

    coordinates: tuple[sympy.Symbol, ...]
    velocities: tuple[sympy.Symbol, ...]
    parameters: dict[str, sympy.Symbol]
    kinetic: sympy.Expr
    potential: sympy.Expr
    dissipation: sympy.Expr
    forces: tuple[sympy.Expr, ...]

    def __post_init__(self) -> None:
        import sympy

        n = len(self.coordinates)
        if n < 1 or len(self.velocities) != n or len(self.forces) != n:
            raise ValueError("a Lagrangian needs as many velocities and generalised forces as coordinates")
        known = set(self.coordinates) | set(self.velocities) | set(self.parameters.values())
        for label, expr in (("kinetic", self.kinetic), ("potential", self.potential),
                            ("dissipation", self.dissipation), *(("force", f) for f in self.forces)):  # fmt: skip
            stray = sympy.sympify(expr).free_symbols - known
            if stray:
                raise ValueError(f"the {label} expression uses undeclared symbols {sorted(map(str, stray))}")

    @property
    def n_dof(self) -> int:
        return len(self.coordinates)


#: The units of the state, by the first letter of its names: every coordinate is an
#: angle (q1..qN, rad; ``coordinate_symbols``) and every velocity its rate (v1..vN).
STATE_UNITS: dict[str, str] = {"q": "rad", "v": "rad/s"}


def state_unit(name: str) -> str:
    """The unit of a state quantity named after a coordinate or velocity (q2, v1_0:
    its first letter, STATE_UNITS); ValueError for any other name."""
    if name[:1] not in STATE_UNITS:
        raise ValueError(f"{name!r} names no coordinate or velocity; allowed: q<i>..., v<i>...")
    return STATE_UNITS[name[0]]


def coordinate_symbols(n: int) -> tuple[tuple[sympy.Symbol, ...], tuple[sympy.Symbol, ...]]:
    """The angles q1..qn and rates v1..vn as real sympy symbols."""
    import sympy

    q = sympy.symbols(f"q1:{n + 1}", real=True)
    v = sympy.symbols(f"v1:{n + 1}", real=True)
    return tuple(q), tuple(v)


def parameter_symbols(specs: tuple[ParameterSpec, ...]) -> dict[str, sympy.Symbol]:
    """A real sympy symbol per parameter, by name."""
    import sympy

    return {spec.name: sympy.Symbol(spec.name, real=True) for spec in specs}
