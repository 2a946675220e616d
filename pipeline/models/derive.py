"""Equations of motion derived from a model's Lagrangian with sympy.

From T, V, R and Q (``pipeline.models.spec.Lagrangian``) Lagrange's equations

    d/dt dT/dq' - dT/dq + dV/dq + dR/dq' = Q

are put in the form M(q) q'' = F(q, q'), using that T = 1/2 q'^T M(q) q' is
quadratic in the rates:

    M = d^2 T / dq'^2
    F_i = Q_i - dV/dq_i - dR/dq'_i - (sum_k d(M q')_i/dq_k q'_k - dT/dq_i)

The ``cubic`` variant is the third-order Taylor truncation of these equations about
q = q' = 0, counting q, q' and q'' as first order (the paper's eq. 13): M truncated
at second order in q, F at third order in (q, q'). Because Lagrange's operator
lowers the order of each homogeneous part of T, V, R by exactly one, this is the
same as deriving the equations from T and V truncated at fourth order, so the cubic
variant is Lagrangian and conserves H = T4 + V4 when R = Q = 0 (``energy``).

Also derived: the linearisation at q = 0 (M0 q'' + C q' + S q = 0, with S split
into its symmetric stiffness d^2 V/dq^2 and the circulatory rest), and the
homogeneous Taylor pieces of M (orders 1, 2) and F (orders 1, 2, 3) that the Hopf
analysis needs. Nothing here touches arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import sympy

from pipeline.models.spec import VARIANTS, Lagrangian

_EPS = sympy.Symbol("_eps", positive=True)


def _trig_taylor(expr: sympy.Expr, order: int) -> sympy.Expr:
    """sin(x) and cos(x) with x = O(eps) replaced by their Maclaurin polynomials up to
    x^order (exact to that order in eps)."""

    def sine(x: sympy.Expr) -> sympy.Expr:
        return sum(((-1) ** k * x ** (2 * k + 1) / math.factorial(2 * k + 1) for k in range((order + 1) // 2)),
                   sympy.Integer(0))  # fmt: skip

    def cosine(x: sympy.Expr) -> sympy.Expr:
        return sum(((-1) ** k * x ** (2 * k) / math.factorial(2 * k) for k in range(order // 2 + 1)), sympy.Integer(0))

    def small(x: sympy.Expr) -> bool:
        return x.has(_EPS) and sympy.expand(x.subs(_EPS, 0)) == 0

    expr = expr.replace(lambda e: isinstance(e, sympy.sin) and small(e.args[0]), lambda e: sine(e.args[0]))
    return expr.replace(lambda e: isinstance(e, sympy.cos) and small(e.args[0]), lambda e: cosine(e.args[0]))


def homogeneous_parts(expr: sympy.Expr, variables: Sequence[sympy.Symbol], order: int) -> list[sympy.Expr]:
    """The homogeneous parts of degree 0..order of ``expr`` in ``variables`` (its
    Taylor expansion about 0, grouped by total degree)."""
    scaled = sympy.sympify(expr).subs({x: _EPS * x for x in variables}, simultaneous=True)
    polynomial = sympy.expand(_trig_taylor(scaled, order))
    if polynomial.has(sympy.Function) and any(f.has(_EPS) for f in polynomial.atoms(sympy.Function)):
        # Some other function of the state (not sin/cos of a small argument): fall back
        # to sympy's series, slower but general.
        polynomial = sympy.expand(sympy.series(scaled, _EPS, 0, order + 1).removeO())
    parts = [sympy.Integer(0)] * (order + 1)
    for term in sympy.Add.make_args(polynomial):
        coefficient, power = term.as_coeff_exponent(_EPS)
        if coefficient.has(_EPS) or not power.is_Integer or power < 0:
            raise ValueError(f"cannot expand {expr} as a power series in {list(variables)}")
        if power <= order:
            parts[int(power)] += coefficient
    return parts


def truncate(expr: sympy.Expr, variables: Sequence[sympy.Symbol], order: int) -> sympy.Expr:
    """The Taylor polynomial of ``expr`` about 0 in ``variables`` up to total degree ``order``."""
    return sympy.Add(*homogeneous_parts(expr, variables, order))


@dataclass(frozen=True)
class Equations:
    """M(q) q'' = F(q, q') for one variant, with the model's symbols and its energy
    H = T + V (the truncated T4 + V4 for ``cubic``), conserved when R = Q = 0."""

    lagrangian: Lagrangian
    variant: str
    mass: sympy.Matrix
    forcing: sympy.Matrix
    energy: sympy.Expr

    @property
    def state(self) -> tuple[sympy.Symbol, ...]:
        """y = (q1..qN, v1..vN)."""
        return self.lagrangian.coordinates + self.lagrangian.velocities


def _mass_matrix(kinetic: sympy.Expr, velocities: Sequence[sympy.Symbol]) -> sympy.Matrix:
    """d^2 T / dq'^2, by way of the momenta dT/dq' (smaller than T, so cheaper to
    differentiate again than T itself)."""
    momenta = [sympy.expand(sympy.diff(kinetic, v)) for v in velocities]
    n = len(velocities)
    return sympy.Matrix(n, n, lambda i, j: sympy.diff(momenta[i], velocities[j]))


def _lagrange(mass: sympy.Matrix, lagrangian: Lagrangian, potential, dissipation, forces) -> sympy.Matrix:
    q, v = lagrangian.coordinates, lagrangian.velocities
    rates = sympy.Matrix(v)
    momentum = mass * rates
    kinetic = (rates.T * mass * rates)[0, 0] / 2
    rows = []
    for i, qi in enumerate(q):
        inertial = sum((sympy.diff(momentum[i], qk) * vk for qk, vk in zip(q, v, strict=True)), sympy.Integer(0))
        inertial -= sympy.diff(kinetic, qi)
        rows.append(forces[i] - sympy.diff(potential, qi) - sympy.diff(dissipation, v[i]) - inertial)
    return sympy.Matrix([sympy.expand(row) for row in rows])


def equations(lagrangian: Lagrangian, variant: str) -> Equations:
    """The equations of motion of ``variant`` ('exact' or 'cubic')."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; allowed: {VARIANTS}")
    q, v = lagrangian.coordinates, lagrangian.velocities
    state = q + v
    mass = _mass_matrix(lagrangian.kinetic, v)
    potential, dissipation, forces = lagrangian.potential, lagrangian.dissipation, lagrangian.forces
    if variant == "cubic":
        mass = mass.applyfunc(lambda entry: truncate(entry, q, 2))
        potential = truncate(potential, q, 4)
        dissipation = truncate(dissipation, state, 4)
        forces = tuple(truncate(force, state, 3) for force in forces)
    # For cubic, F is of order <= 3 by construction (see the module docstring).
    forcing = _lagrange(mass, lagrangian, potential, dissipation, forces)
    rates = sympy.Matrix(v)
    energy = (rates.T * mass * rates)[0, 0] / 2 + potential
    return Equations(lagrangian, variant, mass.applyfunc(sympy.expand), forcing, sympy.expand(energy))


@dataclass(frozen=True)
class Linearisation:
    """M0 q'' + C q' + S q = 0 about q = 0: mass M0, damping C = -dF/dq', and
    S = -dF/dq = stiffness + circulatory, with stiffness = d^2 V/dq^2 (symmetric)
    and circulatory the non-symmetric rest (the follower force)."""

    mass: sympy.Matrix
    damping: sympy.Matrix
    stiffness: sympy.Matrix
    circulatory: sympy.Matrix

    @property
    def total_stiffness(self) -> sympy.Matrix:
        return self.stiffness + self.circulatory


def linearisation(lagrangian: Lagrangian) -> Linearisation:
    """The linearisation at q = q' = 0 (the same for both variants), straight from the
    energies: M0 = d^2 T/dq'^2, C = d^2 R/dq'^2 - dQ/dq', stiffness = d^2 V/dq^2 and
    circulatory = -dQ/dq, all at 0. (T and R are quadratic in the rates, so
    setting q = 0 before differentiating in q' is exact, and the rate-quadratic
    terms of the equations have no linear part.)"""
    q, v = lagrangian.coordinates, lagrangian.velocities
    at_rest = {x: 0 for x in q}
    zero = {x: 0 for x in q + v}
    forces = sympy.Matrix(lagrangian.forces)
    mass = sympy.hessian(lagrangian.kinetic.subs(at_rest), v).subs(zero)
    damping = sympy.hessian(lagrangian.dissipation.subs(at_rest), v).subs(zero) - forces.jacobian(v).subs(zero)
    stiffness = sympy.hessian(lagrangian.potential, q).subs(zero)
    circulatory = -forces.jacobian(q).subs(zero)
    return Linearisation(*(m.applyfunc(sympy.expand) for m in (mass, damping, stiffness, circulatory)))


@dataclass(frozen=True)
class TaylorPieces:
    """Homogeneous parts of the equations about 0: ``mass[k]`` of degree k = 0, 1, 2
    in q, ``forcing[k]`` of degree k = 1, 2, 3 in y (``forcing[0]`` is zero at an
    equilibrium). Enough for the third-order expansion of q'' = M^-1 F."""

    mass: tuple[sympy.Matrix, ...]
    forcing: tuple[sympy.Matrix, ...]


def taylor_pieces(eq: Equations) -> TaylorPieces:
    """The Taylor pieces of ``eq`` (the same for both variants up to third order)."""
    q, state = eq.lagrangian.coordinates, eq.state
    n = eq.lagrangian.n_dof
    mass_parts = [[homogeneous_parts(eq.mass[i, j], q, 2) for j in range(n)] for i in range(n)]
    force_parts = [homogeneous_parts(eq.forcing[i], state, 3) for i in range(n)]
    mass = tuple(sympy.Matrix(n, n, lambda i, j, k=k: mass_parts[i][j][k]) for k in range(3))
    forcing = tuple(sympy.Matrix([force_parts[i][k] for i in range(n)]) for k in range(4))
    return TaylorPieces(mass, forcing)
