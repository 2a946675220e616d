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

Compact forms (what the kernels are printed from, ``Equations.compact_mass`` and
``compact_forcing``): every sin/cos argument that is a linear combination of the
coordinates (q1 - q2, (1 - alpha) q, ...) is kept as one symbol u_j (its definition
in ``Equations.arguments``) through the derivation and the truncation: derivatives
in q_k by the chain rule (d/dq_k = partial/partial q_k + sum_j du_j/dq_k
partial/partial u_j), and the cubic variant expands sin u, cos u in u, not in q,
so that its polynomials stay in powers of u (d - d^3/6, not nine monomials in q1,
q2). Products of sines and cosines of coordinates are first turned into sums
(cos a cos b + sin a sin b = cos(a - b): the chain's mass matrix) for the cubic
variant, and sin^2 + cos^2 = 1 is used for both, whenever the expression does not
grow. ``mass`` and ``forcing`` are the compact forms with the u_j substituted back
(not expanded).
"""

from __future__ import annotations

import functools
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
    scaled = sympy.sympify(expr).xreplace({x: _EPS * x for x in variables})  # simultaneous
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


def _is_linear_form(arg: sympy.Expr, coordinates: Sequence[sympy.Symbol]) -> bool:
    """Whether ``arg`` is a homogeneous linear combination of the coordinates (its
    coefficients free of them), with at least one coordinate."""
    return _linear_form(arg, tuple(coordinates))


@functools.lru_cache(maxsize=65536)
def _linear_form(arg: sympy.Expr, coordinates: tuple[sympy.Symbol, ...]) -> bool:
    if arg.is_Symbol:
        return arg in coordinates
    qs = set(coordinates)
    if not arg.free_symbols & qs:
        return False
    if sympy.expand(arg.subs({q: 0 for q in coordinates})) != 0:
        return False
    return all(not (sympy.diff(arg, q).free_symbols & qs) for q in coordinates)


def _trig_of_forms(expr: sympy.Expr, coordinates: Sequence[sympy.Symbol]) -> list[sympy.Expr]:
    return [f for f in expr.atoms(sympy.sin, sympy.cos) if _is_linear_form(f.args[0], coordinates)]


def _terms(expr: sympy.Expr) -> int:
    return len(sympy.Add.make_args(expr))


def _pythagoras(expr: sympy.Expr, coordinates: Sequence[sympy.Symbol]) -> sympy.Expr:
    """``expr`` expanded with sin(a)^2 = 1 - cos(a)^2 (so sin^2 + cos^2 collapses to 1),
    kept only if it has no more terms than before."""
    expr = sympy.expand(expr)
    squares = {}
    for power in expr.atoms(sympy.Pow):
        base, exponent = power.as_base_exp()
        if isinstance(base, sympy.sin) and exponent.is_Integer and exponent >= 2 and exponent % 2 == 0:
            if _is_linear_form(base.args[0], coordinates):
                squares[power] = (1 - sympy.cos(base.args[0]) ** 2) ** (int(exponent) // 2)
    if not squares:
        return expr
    rewritten = sympy.expand(expr.xreplace(squares))
    return rewritten if _terms(rewritten) <= _terms(expr) else expr


def _products_to_sums(expr: sympy.Expr, coordinates: Sequence[sympy.Symbol]) -> sympy.Expr:
    """``expr`` expanded with every product of two sines/cosines of linear forms of the
    coordinates written as a sum (cos a cos b = (cos(a - b) + cos(a + b)) / 2, ...),
    kept only if it has no more terms than before (cos a cos b + sin a sin b = cos(a - b))."""
    expr = sympy.expand(expr)
    out, changed = [], False
    for term in sympy.Add.make_args(expr):
        factors = []
        for factor in sympy.Mul.make_args(term):
            base, exponent = factor.as_base_exp()
            if isinstance(base, sympy.sin | sympy.cos) and exponent == 2:
                factors += [base, base]
            else:
                factors.append(factor)
        trig = [i for i, f in enumerate(factors)
                if isinstance(f, sympy.sin | sympy.cos) and _is_linear_form(f.args[0], coordinates)]  # fmt: skip
        if len(trig) != 2:
            out.append(term)
            continue
        f, g = factors[trig[0]], factors[trig[1]]
        rest = sympy.Mul(*[h for i, h in enumerate(factors) if i not in trig])
        a, b = f.args[0], g.args[0]
        if isinstance(f, sympy.cos) and isinstance(g, sympy.cos):
            pair = (sympy.cos(a - b) + sympy.cos(a + b)) / 2
        elif isinstance(f, sympy.sin) and isinstance(g, sympy.sin):
            pair = (sympy.cos(a - b) - sympy.cos(a + b)) / 2
        else:
            if isinstance(f, sympy.cos):
                a, b = b, a  # sin a cos b
            pair = (sympy.sin(a + b) + sympy.sin(a - b)) / 2
        out.append(rest * pair)
        changed = True
    if not changed:
        return expr
    rewritten = sympy.expand(sympy.Add(*out))
    return rewritten if _terms(rewritten) <= _terms(expr) else expr


class _Arguments:
    """The linear trigonometric arguments kept as symbols u_j (see the module docstring)."""

    def __init__(self, lagrangian: Lagrangian):
        self.coordinates = lagrangian.coordinates
        known = set(lagrangian.coordinates) | set(lagrangian.velocities) | set(lagrangian.parameters.values())
        self.taken = {str(symbol) for symbol in known}
        self.symbols: dict[sympy.Expr, sympy.Symbol] = {}  # linear form -> u_j

    def _symbol(self, form: sympy.Expr) -> sympy.Symbol:
        if form not in self.symbols:
            index = len(self.symbols)
            name = f"u{index}"
            while name in self.taken:
                name = "_" + name
            self.symbols[form] = sympy.Symbol(name, real=True)
        return self.symbols[form]

    def introduce(self, expr: sympy.Expr) -> sympy.Expr:
        """``expr`` with sin/cos of every linear form that is not a single coordinate
        taken of its u_j instead."""
        mapping = {}
        for call in _trig_of_forms(expr, self.coordinates):
            form = call.args[0]
            if form.is_Symbol:
                continue
            sign = 1
            if form.could_extract_minus_sign():
                form, sign = -form, -1
            mapping[call] = call.func(sign * self._symbol(sympy.expand(form)))
        return expr.xreplace(mapping) if mapping else expr

    @property
    def pairs(self) -> tuple[tuple[sympy.Symbol, sympy.Expr], ...]:
        return tuple((symbol, form) for form, symbol in self.symbols.items())

    def gradient(self, expr: sympy.Expr) -> list[sympy.Expr]:
        """The total derivatives of ``expr`` in every coordinate (chain rule through the
        u_j; each partial derivative taken once)."""
        present = expr.free_symbols
        partials = [(form, sympy.diff(expr, symbol)) for form, symbol in self.symbols.items() if symbol in present]
        out = []
        for q in self.coordinates:
            total = sympy.diff(expr, q) if q in present else sympy.Integer(0)
            for form, partial in partials:
                rate = sympy.diff(form, q)
                if rate != 0:
                    total += rate * partial
            out.append(total)
        return out

    def substitute(self, expr: sympy.Expr) -> sympy.Expr:
        """``expr`` with the u_j replaced by their linear forms (not expanded)."""
        return expr.xreplace({symbol: form for form, symbol in self.symbols.items()})


@dataclass(frozen=True)
class Equations:
    """M(q) q'' = F(q, q') for one variant, with the model's symbols and its energy
    H = T + V (the truncated T4 + V4 for ``cubic``), conserved when R = Q = 0."""

    lagrangian: Lagrangian
    variant: str
    mass: sympy.Matrix
    forcing: sympy.Matrix
    energy: sympy.Expr
    #: (u_j, its linear form in q): the trigonometric arguments kept as symbols.
    arguments: tuple[tuple[sympy.Symbol, sympy.Expr], ...] = ()
    #: M and F in q, q' and the u_j, expanded (``mass``/``forcing`` when None).
    compact_mass: sympy.Matrix | None = None
    compact_forcing: sympy.Matrix | None = None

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


def _lagrange(mass: sympy.Matrix, lagrangian: Lagrangian, potential, dissipation, forces,
             arguments: _Arguments) -> sympy.Matrix:  # fmt: skip
    q, v = lagrangian.coordinates, lagrangian.velocities
    gradient = arguments.gradient
    n = len(q)
    # d/dt dT/dq'_i - dT/dq_i = (M q'')_i + sum_jk (dM_ij/dq_k - 1/2 dM_jk/dq_i) q'_j q'_k:
    # from the gradients of the (small) mass entries, never of T itself.
    slopes = {(j, k): gradient(mass[j, k]) for j in range(n) for k in range(j, n)}

    def slope(j: int, k: int, i: int) -> sympy.Expr:
        return slopes[min(j, k), max(j, k)][i]

    potential_gradient = gradient(potential)
    rows = []
    for i in range(n):
        inertial = sympy.Integer(0)
        for j in range(n):
            for k in range(n):
                christoffel = slope(i, j, k) - slope(j, k, i) / 2
                if christoffel != 0:
                    inertial += christoffel * v[j] * v[k]
        rows.append(forces[i] - potential_gradient[i] - sympy.diff(dissipation, v[i]) - inertial)
    return sympy.Matrix([sympy.expand(row) for row in rows])


def equations(lagrangian: Lagrangian, variant: str) -> Equations:
    """The equations of motion of ``variant`` ('exact' or 'cubic')."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; allowed: {VARIANTS}")
    q, v = lagrangian.coordinates, lagrangian.velocities
    state = q + v
    mass = _mass_matrix(lagrangian.kinetic, v)
    potential, dissipation, forces = lagrangian.potential, lagrangian.dissipation, lagrangian.forces

    def compact(expr: sympy.Expr) -> sympy.Expr:
        expr = _pythagoras(expr, q)
        if variant == "cubic":
            expr = _products_to_sums(expr, q)
        return arguments.introduce(expr)

    arguments = _Arguments(lagrangian)
    mass = mass.applyfunc(compact)
    potential, dissipation = compact(potential), compact(dissipation)
    forces = tuple(compact(sympy.sympify(force)) for force in forces)
    if variant == "cubic":
        units = tuple(symbol for symbol, _ in arguments.pairs)
        mass = mass.applyfunc(lambda entry: truncate(entry, q + units, 2))
        potential = truncate(potential, q + units, 4)
        dissipation = truncate(dissipation, state + units, 4)
        forces = tuple(truncate(force, state + units, 3) for force in forces)
    # For cubic, F is of order <= 3 by construction (see the module docstring).
    forcing = _lagrange(mass, lagrangian, potential, dissipation, forces, arguments)
    mass = mass.applyfunc(sympy.expand)
    rates = sympy.Matrix(v)
    energy = arguments.substitute((rates.T * mass * rates)[0, 0] / 2 + potential)
    return Equations(
        lagrangian, variant, mass.applyfunc(arguments.substitute), forcing.applyfunc(arguments.substitute),
        sympy.expand(energy), arguments.pairs, mass, forcing,
    )  # fmt: skip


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
