"""Source code printed from the derived equations: numpy functions and numba lane code.

Nothing here is hand-written physics: every function body is printed by sympy from
``pipeline.models.derive``. These printing steps make the code fast:

* parameter-only products are hoisted into per-run constants (``constants``), so
  that a kernel forms lam c, mu beta, ... once per run, not at every stage;
* the expressions are printed from the derivation's compact forms (the linear
  trigonometric arguments u_j = q1 - q2, ... as units, ``derive``), and each
  polynomial in the state is factored greedily, Horner-like, on its most common
  state factor (``factor_state``: u (k0 + k1 u^2 - v2^2) + q1 (k2 + k3 q1^2) + ...);
* common subexpressions (``sympy.cse``) are computed once per evaluation;
* a sine or cosine of a unit q_a - q_b is printed from sin q_a, cos q_a, sin q_b,
  cos q_b by the angle-sum formula when the code computes those anyway
  (``expand_unit_trig``: the exact chain's follower force, 3N - 1 -> 2N sines and
  cosines);
* in the numba rate, sin and cos are ``lane_trig``'s branch-free polynomials
  (``LANE_TRIG``; a libm call keeps the lane loop scalar), one ``lane_sincos`` where
  both of one argument are needed (``_paired_trig``).

The mass matrix M(q) is solved numerically, never inverted symbolically: for N <= 2
by the closed-form 2x2 inverse (printed), for larger N by a batched dense solve
(numpy) or an in-place LDL^T factorisation per lane (numba; M is symmetric positive
definite for a valid state), O(N^3) per evaluation. A mass matrix of the chain's
structure is solved in O(N) instead (``runtime.solve_cosine``, printed for numba by
tracing it, ``traced_lines``; M is never formed), from N = STRUCTURED_SOLVE_MIN links
on (5, where the operation counts cross): M_ij(q) = M0_ij cos(q_i - q_j), M0 = M(0)
(``has_cosine_structure``, checked symbolically on the derived equations) with
alpha = M0^-1 tridiagonal, derived in closed form from the derived M0
(``rest_inverse``: K = D M0 D^T block diagonal, 1x1 blocks and at most a trailing
2x2 block, D = P^-1 the bidiagonal difference; the exact chain with its tip mass and
inertia). Its entries are printed as per-run constants, sums of positive terms over
the blocks' pivots (no numerical inversion: accurate to rounding for any tip); a
run whose M0 is not positive definite (a pivot <= 0: a user model's zero mass) gets
NaN constants, so NaN accelerations, an escape, as in the dense solve. The cubic
chain's truncated M_ij = M0_ij (1 - (q_i - q_j)^2 / 2), with M0's lower triangle
constant along its rows (``quadratic_structure``, checked symbolically), is solved in
O(N) from QUADRATIC_SOLVE_MIN links on by the LDL^T of its rank-3 generators
(``runtime.solve_quadratic``, printed inline by tracing it; M0's diagonal and rows are
per-run constants, and the dense solve's pivot floors are kept: the same states are
refused). Any other M (a model whose M0 is not of those forms) is solved densely.

With that cosine structure the forcing holds O(N^2) terms (the centrifugal sums
-sum_j M0_ij sin(q_i - q_j) v_j^2, the exact chain's air damping); from
STRUCTURED_FORCING_MIN links on its dense pair sums sum_j A_ij r(q_i, v_i) m(q_j, v_j)
are applied in O(N) instead, by prefix sums, the band of K = D A D^T and suffix
sums (``structured_forcing``: split by a rule from the derived forcing and checked
symbolically; ``pair_sum_program``), so that the whole rate is O(N).

Where the mass matrix stops being positive definite the model means nothing (the
cubic truncation's M(q) turns singular at large angle differences, near
|q1 - q2| = sqrt(2 (1 + sqrt 3)) = 2.34 rad for the two-bar column): every elimination pivot must stay
above ``MASS_PIVOT_FLOOR`` times either the same pivot of M(0) or its diagonal entry, else the accelerations are NaN
and the engines report the run as escaped (divergent). A step that jumps across the
singular set meets a negative pivot, so it cannot slip through. The exact models
never get there (their M is a Gram matrix, positive definite for every state).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import sympy
from sympy.printing.numpy import NumPyPrinter
from sympy.printing.pycode import PythonCodePrinter

from pipeline.models import lane_trig
from pipeline.models.derive import Equations, Linearisation, TaylorPieces, _pythagoras, _terms


class _SmallPowers:
    """Printer mix-in: small integer powers as products (x*x is faster than x**2 in
    numpy and in numba), and x**-1 as a division."""

    def _print_Pow(self, expr, rational=False):
        base, exp = expr.as_base_exp()
        if exp.is_Integer and 2 <= int(exp) <= 4:
            factor = self.parenthesize(base, 100)
            return "*".join([factor] * int(exp))
        if exp.is_Integer and int(exp) == -1:
            return f"1.0/{self.parenthesize(base, 100)}"
        return super()._print_Pow(expr, rational=rational)


class _NumpyPrinter(_SmallPowers, NumPyPrinter):
    """numpy code for batches of trajectories."""


class _ScalarPrinter(_SmallPowers, PythonCodePrinter):
    """Scalar code for numba: math functions, floats for rationals."""

    def _print_Rational(self, expr):
        return f"{float(expr)!r}"


class _LanePrinter(_ScalarPrinter):
    """Scalar code for the numba rate: sin and cos of an angle (``is_angle`` of the
    symbols in ``angles``) as ``lane_trig``'s branch-free lane_sin and lane_cos (a
    libm call keeps the lane loop scalar); of any other argument, libm's."""

    angles: frozenset = frozenset()

    def _print_sin(self, expr):
        if not is_angle(expr.args[0], self.angles):
            return super()._print_sin(expr)
        return f"{lane_trig.FUNCTIONS['sin']}({self._print(expr.args[0])})"

    def _print_cos(self, expr):
        if not is_angle(expr.args[0], self.angles):
            return super()._print_cos(expr)
        return f"{lane_trig.FUNCTIONS['cos']}({self._print(expr.args[0])})"


#: Largest sum of |coefficients| of a linear form in the coordinates whose sine and
#: cosine the lane code takes from ``lane_trig``: with every coordinate within
#: solver.escape_radius (at most 1e6 rad) such an argument stays within 1e8 rad plus
#: its constant, inside lane_trig.DOMAIN (4.2e8 rad), where those functions are exact;
#: a larger or parameter-scaled argument (sin(k q) of a model of one's own, k = 1e9)
#: could leave it (NaN there: an escape numpy would not see), so it keeps libm's sine.
LANE_TRIG_REACH = 100
#: Largest |constant term| of such an argument (rad).
LANE_TRIG_OFFSET = 1e6


def is_angle(expr: sympy.Expr, angles: frozenset) -> bool:
    """Whether ``expr`` is a linear form in the symbols ``angles`` (coordinates, and
    units defined as such forms) with numeric coefficients whose magnitudes sum to at
    most LANE_TRIG_REACH and a numeric constant within LANE_TRIG_OFFSET."""
    reach = 0.0
    for term, coefficient in sympy.expand(expr).as_coefficients_dict().items():
        if not coefficient.is_number:
            return False
        if term == 1:
            if abs(float(coefficient)) > LANE_TRIG_OFFSET:
                return False
        elif term in angles:
            reach += abs(float(coefficient))
        else:
            return False
    return reach <= LANE_TRIG_REACH


def _angle_symbols(ke: KernelExpressions, coordinates: Sequence[sympy.Symbol]) -> frozenset:
    """The coordinates and the units whose definitions are angles (``is_angle``)."""
    angles = set(coordinates)
    for symbol, definition in ke.units:
        if is_angle(definition, frozenset(angles)):
            angles.add(symbol)
    return frozenset(angles)


#: Whether the numba rate computes sin and cos by ``lane_trig`` (vectorisable
#: polynomials) rather than libm's scalar calls. Data, so that the bench can print
#: both forms in one process; its value enters the models' digest.
LANE_TRIG = True


def _printer(kind: str):
    settings = {"fully_qualified_modules": True, "allow_unknown_functions": False}
    if kind == "numpy":
        return _NumpyPrinter(settings)
    if kind == "lane" and LANE_TRIG:
        return _LanePrinter(settings)
    return _ScalarPrinter(settings)


def hoist_constants(
    exprs: Sequence[sympy.Expr], parameters: Sequence[sympy.Symbol]
) -> tuple[list[sympy.Expr], list[tuple[sympy.Symbol, sympy.Expr]]]:
    """Replace every maximal parameter-only factor or sum in ``exprs`` by a constant
    symbol k0, k1, ...; returns the rewritten expressions and (symbol, definition)."""
    params = set(parameters)
    table: dict[sympy.Expr, sympy.Symbol] = {}

    def constant(e: sympy.Expr) -> sympy.Expr:
        if e.is_Number:
            return e
        if e not in table:
            table[e] = sympy.Symbol(f"k{len(table)}", real=True)
        return table[e]

    def only_parameters(e: sympy.Expr) -> bool:
        return e.free_symbols <= params

    def collected(e: sympy.Expr) -> sympy.Expr:
        """A sum regrouped by its state-dependent factors: sum_m (coefficient_m) m."""
        groups: dict[sympy.Expr, list[sympy.Expr]] = {}
        for term in sympy.Add.make_args(e):
            factors = sympy.Mul.make_args(term)
            state = sympy.Mul(*[f for f in factors if not only_parameters(f)])
            groups.setdefault(state, []).append(sympy.Mul(*[f for f in factors if only_parameters(f)]))
        return sympy.Add(*[sympy.Add(*coefficients) * state for state, coefficients in groups.items()])

    def visit(e: sympy.Expr) -> sympy.Expr:
        if only_parameters(e):
            return constant(e)
        if isinstance(e, sympy.Add):
            e = collected(e)
        if isinstance(e, sympy.Add | sympy.Mul):
            fixed = [a for a in e.args if only_parameters(a)]
            varying = [visit(a) for a in e.args if not only_parameters(a)]
            if len(fixed) > 1 or (fixed and not fixed[0].is_Number):
                fixed = [constant(e.func(*fixed))]
            return e.func(*fixed, *varying)
        if e.args:
            return e.func(*[visit(a) for a in e.args])
        return e

    rewritten = [visit(sympy.sympify(e)) for e in exprs]
    return rewritten, [(symbol, definition) for definition, symbol in table.items()]


def factor_state(expr: sympy.Expr, constants: set) -> sympy.Expr:
    """``expr`` (a sum of products of constants and state factors) factored greedily:
    the state factor (a symbol, or a function call) that occurs in most terms is taken
    out of them, to its smallest power there, recursively (multivariate Horner). Sums
    inside factors are factored too."""

    def fixed(e: sympy.Expr) -> bool:
        return e.is_Number or e.free_symbols <= constants

    def split(term: sympy.Expr) -> tuple[sympy.Expr, dict]:
        coefficient, powers = [], {}
        for factor in sympy.Mul.make_args(term):
            if fixed(factor):
                coefficient.append(factor)
                continue
            base, exponent = factor.as_base_exp()
            if not (exponent.is_Integer and exponent > 0):
                base, exponent = factor, sympy.Integer(1)
            base = inner(base)
            powers[base] = powers.get(base, 0) + int(exponent)
        return sympy.Mul(*coefficient), powers

    def inner(e: sympy.Expr) -> sympy.Expr:
        if isinstance(e, sympy.Add):
            return build([split(t) for t in e.args])
        if e.args and not e.is_Atom and not isinstance(e, sympy.Mul | sympy.Pow):
            return e.func(*[inner(a) for a in e.args])
        return e

    def build(terms: list[tuple[sympy.Expr, dict]]) -> sympy.Expr:
        counts: dict[sympy.Expr, int] = {}
        for _, powers in terms:
            for atom in powers:
                counts[atom] = counts.get(atom, 0) + 1
        if not counts or max(counts.values()) < 2:
            return sympy.Add(*[c * sympy.Mul(*[a**k for a, k in p.items()]) for c, p in terms])
        most = max(counts.values())
        # Ties go to the first in sympy's canonical order (deterministic output).
        best = min((a for a, count in counts.items() if count == most), key=sympy.default_sort_key)
        power = min(p[best] for _, p in terms if best in p)
        taken, rest = [], []
        for c, p in terms:
            if best in p:
                reduced = dict(p)
                reduced[best] -= power
                if not reduced[best]:
                    del reduced[best]
                taken.append((c, reduced))
            else:
                rest.append((c, p))
        factored = sympy.Mul(best**power, build(taken), evaluate=False)
        return sympy.Add(factored, build(rest)) if rest else factored

    expanded = sympy.expand(expr)
    return inner(expanded) if isinstance(expanded, sympy.Add) else expr


def _cse_lines(exprs: Sequence[sympy.Expr], printer, prefix: str = "x") -> tuple[list[str], list[str]]:
    """Assignments of the common subexpressions and the printed reduced expressions."""
    symbols = sympy.numbered_symbols(prefix)
    replacements, reduced = sympy.cse(list(exprs), symbols=symbols, optimizations="basic")
    lines = [f"{symbol} = {printer.doprint(value)}" for symbol, value in replacements]
    return lines, [printer.doprint(e) for e in reduced]


def rate_program(ke: KernelExpressions) -> tuple[list[tuple[sympy.Symbol, sympy.Expr]], list[sympy.Expr]]:
    """The assignments (the units u_j, then the common subexpressions of the mass
    matrix and forcing) and the reduced mass (upper triangle) + forcing expressions."""
    chain = ke.pair_sums
    replacements, reduced = sympy.cse([e for _, e in chain] + ke.mass + ke.forcing + ke.trig,
                                      symbols=sympy.numbered_symbols("x"), optimizations="basic")  # fmt: skip
    defined = list(replacements) + [(symbol, e) for (symbol, _), e in zip(chain, reduced, strict=False)]
    return list(ke.units) + _in_dependency_order(defined), list(reduced[len(chain) :])


def _rate_lines(ke: KernelExpressions, printer) -> tuple[list[str], list[str], list[str], list[str]]:
    """Printed assignments, mass entries (upper triangle), forcing and (structured
    only) cos q_i, sin q_i of the rate. For the lane printer, a sine and a cosine of
    the same argument come from one ``lane_sincos`` call (``_paired_trig``)."""
    replacements, reduced = rate_program(ke)
    pairs: list[tuple[sympy.Symbol, sympy.Symbol, sympy.Expr]] = []
    if isinstance(printer, _LanePrinter):
        printer.angles = _angle_symbols(ke, [sympy.Symbol(name, real=True) for name in ke.state[: ke.n]])
        taken = {*ke.state, *ke.parameters, *ke.constant_names, *ke.solve_names}
        replacements, reduced, pairs = _paired_trig(replacements, reduced, taken, printer.angles)
    lines = [f"{symbol} = {printer.doprint(value)}" for symbol, value in replacements]
    for sine, cosine, argument in reversed(pairs):  # each before its first use (or at the end)
        users = [k for k, (_, value) in enumerate(replacements) if value.has(sine) or value.has(cosine)]
        call = f"{sine}, {cosine} = {lane_trig.FUNCTIONS['sincos']}({printer.doprint(argument)})"
        lines.insert(users[0] if users else len(lines), call)
    values = [printer.doprint(e) for e in reduced]
    m, f = len(ke.mass), len(ke.forcing)
    return lines, values[:m], values[m : m + f], values[m + f :]


def _paired_trig(
    replacements: list[tuple[sympy.Symbol, sympy.Expr]],
    reduced: list[sympy.Expr],
    taken: set[str],
    angles: frozenset,
) -> tuple[
    list[tuple[sympy.Symbol, sympy.Expr]], list[sympy.Expr], list[tuple[sympy.Symbol, sympy.Symbol, sympy.Expr]]
]:
    """The rate program with sin(a) and cos(a) of every angle a (``is_angle``) that
    has both replaced by two symbols (one ``lane_sincos`` call computes them: one argument
    reduction, half the inlined code), and (sine, cosine, a) for each. The symbols'
    names are prefixed with underscores until none is ``taken``."""
    exprs = [value for _, value in replacements] + list(reduced)
    sines = {atom.args[0] for e in exprs for atom in sympy.sympify(e).atoms(sympy.sin)}
    cosines = {atom.args[0] for e in exprs for atom in sympy.sympify(e).atoms(sympy.cos)}
    both = sorted((a for a in sines & cosines if is_angle(a, angles)), key=sympy.default_sort_key)
    if not both:
        return replacements, reduced, []
    stem = "_"
    while any(name.startswith((stem + "sn", stem + "cs")) for name in taken):
        stem = "_" + stem
    pairs, mapping = [], {}
    for k, argument in enumerate(both):
        sine, cosine = sympy.Symbol(f"{stem}sn{k}", real=True), sympy.Symbol(f"{stem}cs{k}", real=True)
        mapping.update({sympy.sin(argument): sine, sympy.cos(argument): cosine})
        pairs.append((sine, cosine, argument))
    replacements = [(symbol, sympy.sympify(value).xreplace(mapping)) for symbol, value in replacements]
    return replacements, [sympy.sympify(e).xreplace(mapping) for e in reduced], pairs


def _unpack(names: Sequence[str], source: str) -> str:
    if not names:
        return ""
    return f"{', '.join(names)}, = {source}"


def _indent(lines: Sequence[str], depth: int = 1) -> str:
    pad = "    " * depth
    return "\n".join(pad + line for line in lines if line)


#: Whether sin/cos of a unit u = q_a - q_b (+ ...) is printed from the sines and
#: cosines of the single coordinates (angle-sum formulas) when that needs fewer
#: transcendental calls per evaluation (``expand_unit_trig``). Data, so that the
#: bench can print both forms in one process.
EXPAND_UNIT_TRIG = True


def _trig_calls(exprs: Sequence[sympy.Expr]) -> set[sympy.Expr]:
    return set().union(*(sympy.sympify(e).atoms(sympy.sin, sympy.cos) for e in exprs)) if exprs else set()


def expand_unit_trig(
    exprs: Sequence[sympy.Expr], arguments: Sequence[tuple[sympy.Symbol, sympy.Expr]]
) -> list[sympy.Expr]:
    """``exprs`` with every sin/cos of a unit u_j whose linear form has coefficients
    +-1 (q_a - q_b: the follower force sin(q_j - q_N) of the exact chain) replaced by
    its angle-sum expansion in sin q_i, cos q_i (sympy's ``expand_trig`` of the form,
    sin(a - b) = sin a cos b - cos a sin b), if and only if that leaves fewer distinct
    sin/cos calls than before: the exact chain's mass matrix already evaluates
    sin q_i and cos q_i of every link (2N calls), so its N - 1 follower-force sines
    become 3 operations each; the two-bar column (sin(q1 - q2), cos(q1 - q2) and no
    cos q_i) keeps its units."""
    calls = _trig_calls(exprs)
    forms = dict(arguments)
    mapping = {}
    for call in calls:
        form = forms.get(call.args[0])
        if form is None:
            continue
        coefficients = sympy.Poly(form, *sorted(form.free_symbols, key=sympy.default_sort_key)).coeffs()
        if all(abs(c) == 1 for c in coefficients):
            mapping[call] = sympy.expand(sympy.expand_trig(call.func(form)))
    if not mapping:
        return list(exprs)
    kept = {call for call in calls if call not in mapping}
    if len(kept | _trig_calls(list(mapping.values()))) >= len(calls):
        return list(exprs)
    return [sympy.sympify(e).xreplace(mapping) for e in exprs]


#: Where the operation counts of one evaluation cross (``bench_flops``): the O(N)
#: structured solve (``runtime.solve_cosine``, 29 N - 27 operations, M not formed)
#: against forming and factoring M (LDL^T, n^3/3 + O(n^2), and N (N + 1) / 2 entries
#: of about six operations each) cross between N = 4 (89 vs 86) and N = 5 (118 vs 145).
#: Measured (numba engine, exact chain, one process, interleaved, pinned; 2026-12-15):
#: 1.02x at N = 5, 2.2x at N = 10, 6.0x at N = 20 over the dense LDL^T.
STRUCTURED_SOLVE_CROSSOVER = 5
#: From this many links on a mass matrix of the chain's structure is solved in O(N)
#: (None: never). Its run-time value enters the models' cache digest
#: (``model.PRINTER_SETTINGS``): code printed with another value is cached apart.
STRUCTURED_SOLVE_MIN: int | None = STRUCTURED_SOLVE_CROSSOVER


def rest_mass(eq: Equations) -> list[list[sympy.Expr]]:
    """M0 = M(q = 0), expanded, as rows (symmetric: each entry from the derived upper
    triangle): what the structure tests, alpha's closed form and the dense solve's
    pivot floors are made from."""
    q = eq.lagrangian.coordinates
    n = len(q)
    at_rest = {x: sympy.Integer(0) for x in q}
    upper = {(i, j): sympy.expand(eq.mass[i, j].xreplace(at_rest)) for i in range(n) for j in range(i, n)}
    return [[upper[min(i, j), max(i, j)] for j in range(n)] for i in range(n)]


def has_cosine_structure(eq: Equations, rest: list[list[sympy.Expr]] | None = None) -> bool:
    """Whether every entry of the derived mass matrix is M0_ij cos(q_i - q_j), M0 the
    mass matrix at q = 0 (``rest``, else ``rest_mass``; checked symbolically with the
    angle-sum formula)."""
    q = eq.lagrangian.coordinates
    rest = rest_mass(eq) if rest is None else rest
    for i in range(len(q)):
        for j in range(i, len(q)):
            if sympy.expand(sympy.expand_trig(eq.mass[i, j] - rest[i][j] * sympy.cos(q[i] - q[j]))) != 0:
                return False
    return True


#: Where the cubic chain's O(N) solve (``runtime.solve_quadratic``, 71 N - 108
#: operations, against the dense LDL^T's N^3 / 3 + O(N^2) and M's N (N + 1) / 2
#: entries) pays. Measured (numba engine, lumped column, one process, interleaved
#: pinned rounds, busy machine, 2026-12-15): 0.93x (best) / 0.85x (paired) at N = 5,
#: 0.89x / 1.12x at N = 6, 5.4x / 4.0x at N = 7, 5.9x / 6.6x at N = 8: the dense
#: kernel falls from 14.1 to 1.7 M trajectory-steps/s between N = 6 and 7 (LLVM stops
#: vectorising the lane loop with the unrolled LDL^T), the O(N) one does not.
QUADRATIC_SOLVE_CROSSOVER = 7
#: From this many links on a mass matrix of the cubic chain's structure
#: (``quadratic_structure``) is solved in O(N) by ``runtime.solve_quadratic``
#: (None: never; at least 3, where the dense solve has one pivot floor per pivot).
#: Its run-time value enters the models' cache digest (``model.PRINTER_SETTINGS``).
QUADRATIC_SOLVE_MIN: int | None = QUADRATIC_SOLVE_CROSSOVER


@dataclass(frozen=True)
class QuadraticStructure:
    """M_ij(q) = M0_ij (1 - (q_i - q_j)^2 / 2) with M0_ij = rows[i - 1] for i > j: what
    ``runtime.solve_quadratic`` needs, as expressions in the parameters."""

    diagonal: tuple[sympy.Expr, ...]  # M0_ii
    rows: tuple[sympy.Expr, ...]  # r_i = M0_ij, j < i, for i = 1 .. N - 1


def quadratic_structure(eq: Equations, rest: list[list[sympy.Expr]] | None = None) -> QuadraticStructure | None:
    """The derived mass matrix's structure for the O(N) solve of the cubic chain, or
    None: every entry M_ij(q) = M0_ij (1 - (q_i - q_j)^2 / 2) (the second-order
    truncation of M0_ij cos(q_i - q_j), so M_ii = M0_ii), and M0's lower triangle
    constant along each row (M0_ij = r_i for j < i: masses at the joints of a chain of
    links, M0 = P diag(m) P^T plus a rotary inertia at its end), both checked
    symbolically (expanded differences exactly zero); N >= 3. ``rest``: M0
    (``rest_mass``) when the caller has it."""
    q = eq.lagrangian.coordinates
    n = len(q)
    if n < 3:
        return None
    rest = rest_mass(eq) if rest is None else rest
    for i in range(1, n):
        if any(sympy.expand(rest[i][j] - rest[i][0]) != 0 for j in range(1, i)):
            return None
    for i in range(n):
        for j in range(i, n):
            if sympy.expand(eq.mass[i, j] - rest[i][j] * (1 - (q[i] - q[j]) ** 2 / 2)) != 0:
                return None
    return QuadraticStructure(tuple(rest[i][i] for i in range(n)), tuple(rest[i][0] for i in range(1, n)))


@dataclass(frozen=True)
class RestInverse:
    """alpha = M0^-1 in closed form, for the structured solve: tridiagonal, each entry
    a polynomial in the parameters and the reciprocals ``symbols`` = 1 / ``pivots``
    (the 1x1 blocks k_i of K = D M0 D^T and the determinant of its trailing 2x2
    block, expanded). M0 (so M(q) at every q) is positive definite if and only if
    every pivot and every one of ``checks`` (the 2x2 block's leading entry) is > 0."""

    pivots: tuple[sympy.Expr, ...]
    checks: tuple[sympy.Expr, ...]
    symbols: tuple[sympy.Symbol, ...]
    diagonal: tuple[sympy.Expr, ...]  # alpha_ii
    upper: tuple[sympy.Expr, ...]  # alpha_i,i+1


#: Exact rational parameter points (index t: parameter k takes (2 + 3 k + t) / (3 + k + 2 t))
#: at which alpha M0 = I is verified with sympy Rationals; points where a pivot
#: vanishes are skipped, and this many must remain.
REST_INVERSE_CHECKS = 3


def rest_inverse(eq: Equations, rest: list[list[sympy.Expr]] | None = None) -> RestInverse | None:
    """alpha = M0^-1 derived symbolically (M0 the mass matrix at q = 0), when it is of
    the chain's form, else None (the kernels then solve densely).

    The rule: with D = P^-1 (1 on the diagonal, -1 on the superdiagonal; P the upper
    triangle of ones), K = D M0 D^T (K_ij = M0_ij - M0_i+1,j - M0_i,j+1 + M0_i+1,j+1)
    must be block diagonal with 1x1 blocks and at most one trailing 2x2 block, exactly
    (expanded). That holds for M0 = P diag(m) P^T + J e_N e_N^T (masses m_i at the
    joints of a chain of links, a rotary inertia J at its end: K = diag(m) plus J in
    the trailing block). Then alpha = D^T K^-1 D with K^-1 blockwise (1 / k_i; the 2x2
    inverse over its expanded determinant, m_N-1 m_N + J (m_N-1 + m_N) for the
    chain: no cancellation), whose entries outside the tridiagonal band are verified
    to be exactly zero, and alpha M0 = I is verified exactly at REST_INVERSE_CHECKS
    rational parameter points. Nothing is inverted numerically: for the chain alpha's
    entries are sums of terms of one sign, accurate to rounding for any tip. ``rest``:
    M0 (``rest_mass``) when the caller has it."""
    n = eq.lagrangian.n_dof
    if n < 2:
        return None
    rest = rest_mass(eq) if rest is None else rest

    def m0(i: int, j: int) -> sympy.Expr:
        return rest[i][j] if i < n and j < n else sympy.Integer(0)

    k = [[sympy.expand(m0(i, j) - m0(i + 1, j) - m0(i, j + 1) + m0(i + 1, j + 1)) for j in range(n)] for i in range(n)]
    trailing = k[n - 2][n - 1] != 0
    for i in range(n):
        for j in range(i + 1, n):
            if k[i][j] != 0 and not (i, j) == (n - 2, n - 1):
                return None
    singles = n - 2 if trailing else n
    if any(k[i][i] == 0 for i in range(singles)):
        return None
    symbols = tuple(sympy.Symbol(f"rest_w{i}", real=True) for i in range(singles + (1 if trailing else 0)))
    inverse: dict[tuple[int, int], sympy.Expr] = {(i, i): symbols[i] for i in range(singles)}
    pivots = [k[i][i] for i in range(singles)]
    checks: list[sympy.Expr] = []
    if trailing:
        a, b = n - 2, n - 1
        determinant = sympy.expand(k[a][a] * k[b][b] - k[a][b] ** 2)
        if determinant == 0:
            return None
        pivots.append(determinant)
        checks.append(k[a][a])
        r = symbols[-1]
        inverse.update({(a, a): k[b][b] * r, (b, b): k[a][a] * r, (a, b): -k[a][b] * r, (b, a): -k[a][b] * r})

    def w(i: int, j: int) -> sympy.Expr:
        return inverse.get((i, j), sympy.Integer(0)) if i >= 0 and j >= 0 else sympy.Integer(0)

    def alpha(i: int, j: int) -> sympy.Expr:  # (D^T W D)_ij, D_ii = 1, D_i,i+1 = -1
        return sympy.collect(sympy.expand(w(i, j) - w(i - 1, j) - w(i, j - 1) + w(i - 1, j - 1)), symbols)

    for i in range(n):  # outside the band: only where some entry of W enters
        for j in range(i + 2, n):
            if any(key in inverse for key in ((i, j), (i - 1, j), (i, j - 1), (i - 1, j - 1))) and alpha(i, j) != 0:
                return None
    result = RestInverse(tuple(pivots), tuple(checks), symbols, tuple(alpha(i, i) for i in range(n)),
                         tuple(alpha(i, i + 1) for i in range(n - 1)))  # fmt: skip
    return result if _inverts_at_rational_points(result, rest, list(eq.lagrangian.parameters.values())) else None


def _inverts_at_rational_points(inverse: RestInverse, rest: list[list[sympy.Expr]], parameters: list) -> bool:
    """Whether alpha M0 = I exactly at REST_INVERSE_CHECKS rational parameter points."""
    n = len(rest)
    checked, t = 0, 0
    while checked < REST_INVERSE_CHECKS and t < 4 * REST_INVERSE_CHECKS:
        point = {s: sympy.Rational(2 + 3 * k + t, 3 + k + 2 * t) for k, s in enumerate(parameters)}
        t += 1
        pivots = [sympy.sympify(p).xreplace(point) for p in inverse.pivots]
        if any(p == 0 for p in pivots):
            continue
        point.update({s: 1 / p for s, p in zip(inverse.symbols, pivots, strict=True)})
        d = [sympy.sympify(e).xreplace(point) for e in inverse.diagonal]
        u = [sympy.sympify(e).xreplace(point) for e in inverse.upper]
        m = [[sympy.sympify(e).xreplace(point) for e in row] for row in rest]
        for i in range(n):
            for j in range(n):
                value = d[i] * m[i][j]
                if i > 0:
                    value += u[i - 1] * m[i - 1][j]
                if i < n - 1:
                    value += u[i] * m[i + 1][j]
                if value != (1 if i == j else 0):
                    return False
        checked += 1
    return checked == REST_INVERSE_CHECKS


#: Where the forcing's dense pair sums pay in O(N) (``structured_forcing``): the
#: exact chain's four centrifugal and air-damping sums, N (N - 1) entries each,
#: printed as about 2 N (N - 1) operations, against prefix sums, K's band and suffix
#: sums (about 6 N each). Operations of one rate evaluation (``bench_flops``) 331 ->
#: 266, 969 -> 581, 2977 -> 1211, 9993 -> 2471 at N = 5, 10, 20, 40. Measured (numba
#: engine, exact chain, one process, interleaved, pinned, best of 3-5 on a busy
#: machine; 2026-12-15): 1.08-1.12x at N = 5, 1.10-1.29x at N = 10, 1.17-1.26x at
#: N = 20 (below 40 the 2N sin/cos calls per evaluation, scalar libm, dominate),
#: 2.39x at N = 40; the first compile 282 -> 127 s at N = 40.
STRUCTURED_FORCING_CROSSOVER = 5
#: From this many links on, a model whose mass matrix has the cosine structure
#: (``has_cosine_structure``) gets its forcing printed with its dense pair sums in
#: O(N) (``structured_forcing``; None: never). Its run-time value enters the models'
#: cache digest (``PRINTER_DEFAULTS``, ``model.PRINTER_SETTINGS``).
STRUCTURED_FORCING_MIN: int | None = STRUCTURED_FORCING_CROSSOVER

#: A link's coordinate and velocity in a pair sum's row and column monomials.
LINK_Q = sympy.Symbol("_link_q", real=True)
LINK_V = sympy.Symbol("_link_v", real=True)


@dataclass(frozen=True)
class PairSum:
    """One dense pair sum of the forcing: in row i, sum_{j != i} A_ij r(q_i, v_i)
    m(q_j, v_j), with ``row`` r and ``column`` m monomials of one link's state (in
    LINK_Q, LINK_V) and A a matrix of the parameters. It is applied as r_i (A m)_i,
    A m = P (K (P^T m)) in O(N): P^T m prefix sums, K = D A D^T tridiagonal (``band``:
    its nonzero entries (i, j, value), |i - j| <= 1), P suffix sums (P the upper
    triangle of ones, D = P^-1). A's diagonal, which the sum leaves out, is chosen to
    make K sparse (``_free_diagonal``); its terms d_i r_i m_i are taken off again in
    the remainder."""

    row: sympy.Expr
    column: sympy.Expr
    band: tuple[tuple[int, int, sympy.Expr], ...]

    def at(self, expr: sympy.Expr, link: int, q: Sequence[sympy.Symbol], v: Sequence[sympy.Symbol]) -> sympy.Expr:
        """``expr`` (row or column) of link ``link``."""
        return expr.xreplace({LINK_Q: q[link], LINK_V: v[link]})


@dataclass(frozen=True)
class StructuredForcing:
    """The forcing as F_i = remainder_i + sum_p row_p(i) (A_p column_p)_i
    (``structured_forcing``): the remainder has the few terms of each row (springs,
    dampers, follower load, gravity), the pair sums the dense ones."""

    remainder: tuple[sympy.Expr, ...]
    sums: tuple[PairSum, ...]


def _pair_sum_ops(n: int, band: int) -> int:
    """Operations of one pair sum in the O(N) form: prefix and suffix sums (2 (n - 1)),
    K's band (a product and a sum per entry), r_i times the sum and its addition (2 n)."""
    return 4 * n - 2 + 2 * band


def _free_diagonal(a: dict[tuple[int, int], sympy.Expr], n: int) -> list[sympy.Expr]:
    """A diagonal for the matrix ``a`` (off-diagonal entries; absent ones 0) that
    zeroes K_i,i+1 of K = D A D^T (K_ij = A_ij - A_i+1,j - A_i,j+1 + A_i+1,j+1) for
    every i, and K_00: A_i+1,i+1 = A_i,i+1 - A_i,i+2 + A_i+1,i+2, A_00 = A_10 + A_01 - A_11.
    For M0 = P diag(m) P^T's off-diagonal part this is M0's own diagonal but for
    m_1 (and for a tip inertia), so K = diag(0, m_2, ..., m_N)."""

    def entry(i: int, j: int) -> sympy.Expr:
        return a.get((i, j), sympy.Integer(0))

    diagonal = [sympy.Integer(0)] * n
    for i in range(n - 1):
        diagonal[i + 1] = sympy.expand(entry(i, i + 1) - entry(i, i + 2) + entry(i + 1, i + 2))
    if n > 1:
        diagonal[0] = sympy.expand(entry(1, 0) + entry(0, 1) - diagonal[1])
    return diagonal


def _tridiagonal_congruence(a: dict[tuple[int, int], sympy.Expr], n: int) -> dict[tuple[int, int], sympy.Expr] | None:
    """K = D A D^T's nonzero entries (expanded) if K is tridiagonal exactly, else None."""

    def entry(i: int, j: int) -> sympy.Expr:
        return a.get((i, j), sympy.Integer(0))

    def k(i: int, j: int) -> sympy.Expr:
        return sympy.expand(entry(i, j) - entry(i + 1, j) - entry(i, j + 1) + entry(i + 1, j + 1))

    for i in range(n):
        for j in range(n):
            if abs(i - j) > 1 and k(i, j) != 0:
                return None
    band = {(i, j): k(i, j) for i in range(n) for j in range(max(0, i - 1), min(n, i + 2))}
    return {key: value for key, value in band.items() if value != 0}


def _vanishes(expr: sympy.Expr, coordinates: Sequence[sympy.Symbol]) -> bool:
    """Whether ``expr``, a polynomial in sin q_k, cos q_k and the rest, is zero given
    sin^2 + cos^2 = 1 (each sin q_k^(2m + e) written sin q_k^e (1 - cos q_k^2)^m: a
    normal form)."""
    expr = sympy.expand(sympy.expand_trig(expr))
    mapping = {}
    for power in expr.atoms(sympy.Pow):
        base, exponent = power.as_base_exp()
        if isinstance(base, sympy.sin) and base.args[0] in coordinates and exponent.is_Integer and exponent >= 2:
            half, odd = divmod(int(exponent), 2)
            mapping[power] = base**odd * (1 - sympy.cos(base.args[0]) ** 2) ** half
    return sympy.expand(expr.xreplace(mapping)) == 0


def structured_forcing(eq: Equations) -> StructuredForcing | None:
    """The derived forcing split into its dense pair sums and an O(N) remainder, or
    None when no pair sum pays (the kernels then print the forcing as it is).

    The rule (no model named): every F_i is expanded in sin q_k, cos q_k (angle-sum
    formulas); a term whose state factors belong to row i's link and to exactly one
    other link j is a pair term c r(q_i, v_i) m(q_j, v_j), c in the parameters; the
    pair terms of one (r, m) make a matrix A. A pattern is applied in O(N) (``PairSum``)
    when K = D A D^T is exactly tridiagonal for a diagonal of A that ``_free_diagonal``
    picks, and that form takes fewer operations than the printed entries (two per
    entry). Every other term stays in the remainder, with the chosen diagonal's terms
    d_i r_i m_i taken off; the split is used only if that remainder has fewer terms
    than the forcing as printed otherwise. Checked symbolically: F_i = remainder_i +
    sum r_i (A m)_i exactly (``_vanishes``), K off its band exactly zero. For a mass matrix of the
    cosine structure the velocity-quadratic terms are the centrifugal sums
    -sum_j M0_ij sin(q_i - q_j) v_j^2 = -sin q_i (M0 (cos q v^2))_i + cos q_i (M0 (sin q v^2))_i
    (two patterns, K = D M0 D^T diagonal); the exact chain's air damping, a
    dissipation of the same structure, gives two more."""
    q, v = eq.lagrangian.coordinates, eq.lagrangian.velocities
    n = len(q)
    link = {x: k for k, x in enumerate(q)} | {x: k for k, x in enumerate(v)}
    rows = [sympy.expand(sympy.expand_trig(f)) for f in eq.forcing]
    local: list[list[sympy.Expr]] = [[] for _ in range(n)]
    groups: dict[tuple[sympy.Expr, sympy.Expr], dict[tuple[int, int], sympy.Expr]] = {}
    terms: dict[tuple[sympy.Expr, sympy.Expr], list[tuple[int, sympy.Expr]]] = {}
    for i, row in enumerate(rows):
        for term in sympy.Add.make_args(row):
            coefficient, factors, mixed = [], {}, False
            for factor in sympy.Mul.make_args(term):
                links = {link[s] for s in factor.free_symbols if s in link}
                if not links:
                    coefficient.append(factor)
                elif len(links) == 1:
                    factors.setdefault(links.pop(), []).append(factor)
                else:
                    mixed = True
            others = set(factors) - {i}
            if mixed or len(others) != 1:
                local[i].append(term)
                continue
            (j,) = others
            key = (
                sympy.Mul(*factors.get(i, [])).xreplace({q[i]: LINK_Q, v[i]: LINK_V}),
                sympy.Mul(*factors[j]).xreplace({q[j]: LINK_Q, v[j]: LINK_V}),
            )
            entries = groups.setdefault(key, {})
            entries[i, j] = entries.get((i, j), sympy.Integer(0)) + sympy.Mul(*coefficient)
            terms.setdefault(key, []).append((i, term))
    sums: list[PairSum] = []
    matrices: list[dict[tuple[int, int], sympy.Expr]] = []
    for key, entries in groups.items():
        a = {ij: value for ij, value in ((ij, sympy.expand(c)) for ij, c in entries.items()) if value != 0}
        band = None
        if 2 * len(a) > _pair_sum_ops(n, 0):  # the cheap test first
            diagonal = _free_diagonal(a, n)
            full = {**a, **{(k, k): d for k, d in enumerate(diagonal) if d != 0}}
            band = _tridiagonal_congruence(full, n)
        if band is None or _pair_sum_ops(n, len(band)) >= 2 * len(a):
            for i, term in terms[key]:
                local[i].append(term)
            continue
        pair = PairSum(key[0], key[1], tuple((i, j, value) for (i, j), value in band.items()))
        sums.append(pair)
        matrices.append(full)
        for k, d in enumerate(diagonal):
            local[k].append(-d * pair.at(pair.row, k, q, v) * pair.at(pair.column, k, q, v))
    remainder = tuple(_pythagoras(sympy.Add(*row), q) for row in local)
    printed = eq.forcing if eq.compact_forcing is None else eq.compact_forcing
    if not sums or sum(map(_terms, remainder)) >= sum(_terms(sympy.expand(f)) for f in printed):
        return None  # nothing to apply, or the expansion made the rest longer than the forcing
    for i in range(n):
        applied = sympy.Add(*[
            value * pair.at(pair.row, i, q, v) * pair.at(pair.column, j, q, v)
            for pair, full in zip(sums, matrices, strict=True)
            for (r, j), value in full.items()
            if r == i
        ])  # fmt: skip
        if not _vanishes(eq.forcing[i] - remainder[i] - applied, q):
            return None
    return StructuredForcing(remainder, tuple(sums))


def pair_sum_program(
    sums: Sequence[PairSum],
    band: Sequence[Sequence[sympy.Expr]],
    q: Sequence[sympy.Symbol],
    v: Sequence[sympy.Symbol],
    taken: frozenset[str] = frozenset(),
) -> tuple[list[tuple[sympy.Symbol, sympy.Expr]], list[list[sympy.Expr]]]:
    """Assignments computing each pair sum's (A m)_i in O(N) (prefix sums ps, then
    pz_i = pz_i+1 + sum_j K_ij ps_j: the suffix sums of K's rows) with K's entries
    ``band`` (per sum, in ``PairSum.band`` order: the hoisted constants), and per sum
    the N expressions of (A m)_i (a symbol, or 0). Assignments that would only copy a
    value are left out (their value is used instead). The names are prefixed with
    underscores until none is in ``taken`` (the model's state and parameter names)."""
    stem = "p"
    while any(name.startswith((stem + "s", stem + "z")) for name in taken):
        stem = "_" + stem
    n = len(q)
    assignments: list[tuple[sympy.Symbol, sympy.Expr]] = []
    values: list[list[sympy.Expr]] = []
    for p, (pair, entries) in enumerate(zip(sums, band, strict=True)):
        prefix: list[sympy.Expr] = []
        for k in range(n):
            value = pair.at(pair.column, k, q, v) + (prefix[-1] if prefix else 0)
            symbol = sympy.Symbol(f"{stem}s{p}_{k}", real=True)
            assignments.append((symbol, value))
            prefix.append(symbol)
        rows: dict[int, list[sympy.Expr]] = {}
        for (i, j, _), constant in zip(pair.band, entries, strict=True):
            rows.setdefault(i, []).append(constant * prefix[j])
        suffix: list[sympy.Expr] = [sympy.Integer(0)] * n
        running: sympy.Expr = sympy.Integer(0)
        for i in range(n - 1, -1, -1):
            if i in rows:
                symbol = sympy.Symbol(f"{stem}z{p}_{i}", real=True)
                assignments.append((symbol, running + sympy.Add(*rows[i])))
                running = symbol
            suffix[i] = running
        values.append(suffix)
    used = set().union(*(e.free_symbols for _, e in assignments)) | {s for row in values for s in row if s.is_Symbol}
    return [(s, e) for s, e in assignments if s in used], values


def _in_dependency_order(
    assignments: Sequence[tuple[sympy.Symbol, sympy.Expr]],
) -> list[tuple[sympy.Symbol, sympy.Expr]]:
    """``assignments`` reordered so that each comes after those it uses, otherwise in
    the given order (unchanged if it already is)."""
    definitions = dict(assignments)
    done: set[sympy.Symbol] = set()
    out: list[tuple[sympy.Symbol, sympy.Expr]] = []
    for symbol, _ in assignments:
        stack = [symbol]
        while stack:
            top = stack[-1]
            if top in done:
                stack.pop()
                continue
            missing = [s for s in definitions[top].free_symbols if s in definitions and s not in done]
            if missing:
                stack.extend(sorted(missing, key=str))
                continue
            stack.pop()
            done.add(top)
            out.append((top, definitions[top]))
    return out


class _Traced:
    """A value that records the arithmetic done on it as lines of code (``traced_lines``)."""

    def __init__(self, name: str, lines: list[str]):
        self.name, self.lines = name, lines

    def _emit(self, expression: str) -> _Traced:
        name = f"a{len(self.lines)}"
        self.lines.append(f"{name} = {expression}")
        return _Traced(name, self.lines)

    @staticmethod
    def _text(value) -> str:
        return value.name if isinstance(value, _Traced) else repr(float(value))

    def __add__(self, other):
        return self._emit(f"{self.name} + {self._text(other)}")

    def __radd__(self, other):
        return self._emit(f"{self._text(other)} + {self.name}")

    def __sub__(self, other):
        return self._emit(f"{self.name} - {self._text(other)}")

    def __rsub__(self, other):
        return self._emit(f"{self._text(other)} - {self.name}")

    def __mul__(self, other):
        return self._emit(f"{self.name} * {self._text(other)}")

    def __rmul__(self, other):
        return self._emit(f"{self._text(other)} * {self.name}")

    def __truediv__(self, other):
        return self._emit(f"{self.name} / {self._text(other)}")

    def __rtruediv__(self, other):
        return self._emit(f"{self._text(other)} / {self.name}")

    def __neg__(self):
        return self._emit(f"-{self.name}")


def traced_lines(function, *arguments: Sequence[str]) -> tuple[list[str], list[str]]:
    """Straight-line code of ``function`` applied to lists of named scalars (each
    argument a list of names): the assignments (a0 = ..., a1 = ...) and the names of
    the results. No physics: the arithmetic of a runtime helper, printed."""
    lines: list[str] = []
    results = function(*[[_Traced(name, lines) for name in names] for names in arguments])
    return lines, [r.name for r in results]


def _traced_reciprocal(pivot: _Traced, floor: _Traced) -> _Traced:
    """``runtime.checked_reciprocal`` printed for a lane: 1 / pivot above the floor,
    else NaN (a select: the NaN reaches every acceleration of the lane)."""
    return pivot._emit(f"1.0 / {pivot.name} if {pivot.name} > {_Traced._text(floor)} else math.nan")


class KernelExpressions:
    """The accelerations' ingredients after hoisting: per-run constants k_i (from the
    parameters), the mass matrix (upper triangle) and forcing in the state and k.
    With the chain's structure (``structured``) the mass matrix is not formed: alpha =
    M0^-1 in closed form (``rest_inverse``, in the parameters) and cos q_i, sin q_i
    (``trig``) are what the O(N) solve needs."""

    def __init__(self, eq: Equations):
        lagrangian = eq.lagrangian
        self.n = lagrangian.n_dof
        self.state = [str(s) for s in eq.state]
        self.parameters = list(lagrangian.parameters)
        n = self.n
        q, v = lagrangian.coordinates, lagrangian.velocities
        mass = eq.mass if eq.compact_mass is None else eq.compact_mass
        forcing = list(eq.forcing if eq.compact_forcing is None else eq.compact_forcing)
        solve = STRUCTURED_SOLVE_MIN is not None and n >= STRUCTURED_SOLVE_MIN
        pairs = STRUCTURED_FORCING_MIN is not None and n >= STRUCTURED_FORCING_MIN
        #: alpha = M0^-1 in closed form when the structured solve is used, else None.
        self.rest_inverse: RestInverse | None = None
        rest = rest_mass(eq)
        inverse = rest_inverse(eq, rest) if solve else None  # the cheap test first: K = D M0 D^T
        cosine = (inverse is not None or pairs) and has_cosine_structure(eq, rest)
        self.rest_inverse = inverse if cosine else None
        self.structured = self.rest_inverse is not None
        #: The cubic chain's O(N) solve (``quadratic_structure``), or None.
        quadratic = QUADRATIC_SOLVE_MIN is not None and n >= max(3, QUADRATIC_SOLVE_MIN) and not cosine
        self.quadratic: QuadraticStructure | None = quadratic_structure(eq, rest) if quadratic else None
        #: The forcing's dense pair sums and its remainder (``structured_forcing``), or None:
        #: with the cosine structure, or with the quadratic one where its solve is used
        #: (then the whole rate is O(N)).
        split_forcing = pairs and (cosine or self.quadratic is not None)
        self.structured_forcing: StructuredForcing | None = structured_forcing(eq) if split_forcing else None
        split = self.structured_forcing
        if split is not None:  # F_i = remainder_i + sum_p r_p(q_i, v_i) (A_p m_p)_i, the sums as placeholders
            placeholders = [
                [sympy.Symbol(f"_pair{p}_{i}", real=True) for i in range(n)] for p in range(len(split.sums))
            ]
            forcing = [split.remainder[i] + sympy.Add(*[pair.at(pair.row, i, q, v) * z[i]
                                                        for pair, z in zip(split.sums, placeholders, strict=True)])
                       for i in range(n)]  # fmt: skip
        upper = [mass[i, j] for i in range(n) for j in range(i, n)]
        if self.quadratic is not None:  # M not formed: M0's diagonal and rows, per-run constants
            upper = [*self.quadratic.diagonal, *self.quadratic.rows]
        arguments = list(eq.arguments)
        if EXPAND_UNIT_TRIG and arguments:
            rewritten = expand_unit_trig(upper + forcing, arguments)
            upper, forcing = rewritten[: len(upper)], rewritten[len(upper) :]
            used = set().union(*(e.free_symbols for e in rewritten))
            arguments = [(symbol, form) for symbol, form in arguments if symbol in used]
        self.trig: list[sympy.Expr] = []
        if self.structured:
            self.trig = [sympy.cos(x) for x in q] + [sympy.sin(x) for x in q]
            upper = []
            used = set().union(*(e.free_symbols for e in forcing))
            arguments = [(symbol, form) for symbol, form in arguments if symbol in used]
        forms = [form for _, form in arguments]
        band = [value for pair in split.sums for _, _, value in pair.band] if split is not None else []
        exprs, self.constants = hoist_constants(forms + upper + list(forcing) + band,
                                                list(lagrangian.parameters.values()))  # fmt: skip
        konst = {symbol for symbol, _ in self.constants}
        #: (u_j, its definition in the state and the constants), computed first.
        self.units = [(symbol, expr) for (symbol, _), expr in zip(arguments, exprs, strict=False)]
        #: The pair sums' O(N) assignments (``pair_sum_program``), computed before the forcing.
        self.pair_sums: list[tuple[sympy.Symbol, sympy.Expr]] = []
        if split is not None:  # K's hoisted entries, per sum; the placeholders replaced by the sums
            constants, start = [], len(exprs) - len(band)
            for pair in split.sums:
                constants.append(exprs[start : start + len(pair.band)])
                start += len(pair.band)
            taken = frozenset(self.state) | frozenset(self.parameters)
            self.pair_sums, values = pair_sum_program(split.sums, constants, q, v, taken)
            mapping = {z: value for zs, row in zip(placeholders, values, strict=True)
                       for z, value in zip(zs, row, strict=True)}  # fmt: skip
            exprs = [e.xreplace(mapping) for e in exprs[: len(exprs) - len(band)]]
        exprs = [factor_state(e, konst) for e in exprs[len(forms) :]]
        #: The mass matrix's upper triangle in the state and the constants; with the
        #: quadratic solve M0's diagonal then its rows (``QuadraticStructure``) instead.
        self.mass = exprs[: len(upper)]
        self.forcing = exprs[len(upper) :]
        self.constant_names = [str(symbol) for symbol, _ in self.constants]
        #: The per-run constants of the structured solve: alpha_ii, then alpha_i,i+1.
        self.alpha_names = [f"ad{i}" for i in range(n)] + [f"au{i}" for i in range(n - 1)] if self.structured else []
        #: The dense solve's per-run pivot floors (``MASS_PIVOT_FLOOR`` x the pivots of
        #: M0 = M(0), ``rest_pivot_floors``): one for N = 2 (of the determinant), N for N >= 3.
        #: Where M0 holds no parameter the floors are numbers, printed as literals
        #: (``floors``: what the solve compares with, names or numbers).
        self.rest_upper: list[sympy.Expr] = []
        self.floor_names: list[str] = []
        self.floors: list[str] = []
        if not self.structured and n >= 2:
            self.rest_upper = [rest[i][j] for i in range(n) for j in range(i, n)]
            if any(e.free_symbols for e in self.rest_upper):
                self.floor_names = ["pf0"] if n == 2 else [f"pf{k}" for k in range(n)]
                self.floors = list(self.floor_names)
            elif n == 2:
                m00 = float(self.rest_upper[0])
                floor = float(self.determinant_floor())
                self.floors = [repr(floor) if m00 > 0 and floor > 0 else "math.nan"]
            else:
                from pipeline.models.runtime import rest_pivot_floors

                numbers = [float(f) for f in rest_pivot_floors(self.rest_upper, n, MASS_PIVOT_FLOOR)]
                self.floors = [repr(f) if f == f else "math.nan" for f in numbers]  # NaN: M0 not definite
        #: Every per-run constant of the solve, after ``constant_names``.
        self.solve_names = self.alpha_names + self.floor_names

    def determinant_floor(self) -> sympy.Expr:
        """MASS_PIVOT_FLOOR x det M0 (two degrees of freedom), expanded: for a chain a
        polynomial in the masses with positive terms, no cancellation."""
        m00, m01, m11 = self.rest_upper
        return sympy.Float(MASS_PIVOT_FLOOR) * sympy.expand(m00 * m11 - m01 * m01)

    def program(self) -> tuple[list[tuple[sympy.Symbol, sympy.Expr]], list[sympy.Expr]]:
        """The rate as assignments (the u_j, then the common subexpressions) and the
        reduced mass (upper triangle) and forcing expressions after them."""
        return rate_program(self)

    def mass_index(self, i: int, j: int) -> int:
        i, j = min(i, j), max(i, j)
        return i * self.n - i * (i - 1) // 2 + (j - i)


#: Smallest admissible LDL^T pivot of M(q): a pivot passes above this fraction of
#: either the same pivot of M0 = M(0) (for two links det M(q) / det M0) or its own
#: diagonal entry of M(q) (for two links 1 - m01^2 / (m00 m11)). Below both, M is
#: singular to working accuracy, or indefinite, and the state outside the model's
#: validity: NaN accelerations. Either suffices: a heavy tip makes M nearly rank one
#: at every state (relative pivots 1 / (2 N tip_mass): below 1e-6 from tip_mass
#: 1.25e4 at N = 40, every such run a false escape at t = 0, when only the diagonal
#: counted), and a model may lose inertia away from rest (a pivot 1e7 below its rest
#: value at a valid state) where only the rest pivots would count. An M0 that is not
#: positive definite (a user model's parameters) makes every solve of the run NaN.
MASS_PIVOT_FLOOR = 1e-6

_HEADER = [
    '"""Generated from the model\'s Lagrangian by pipeline.models.codegen: do not edit."""',
    "import math",
    "import numpy",
    "from pipeline.models.runtime import full, matrices, positive_reciprocals, rest_pivot_floors",
    "from pipeline.models.runtime import solve_batch, solve_cosine, solve_quadratic",
    "",
    f"MASS_PIVOT_FLOOR = {MASS_PIVOT_FLOOR!r}",
    "",
]


#: Terms of a sum per printed line: Python's compiler recurses once per operator of an
#: expression, and the 40-link chain's energy (~2000 terms) on one line exceeded its
#: recursion limit (RecursionError when the kernel module was compiled).
SUM_TERMS_PER_LINE = 200


def _sum_lines(name: str, expr: sympy.Expr, printer) -> list[str]:
    """``name = expr`` printed as one line, or, for a sum of more than
    SUM_TERMS_PER_LINE terms, as a running sum over several lines."""
    terms = sympy.Add.make_args(expr)
    if len(terms) <= SUM_TERMS_PER_LINE:
        return [f"{name} = {printer.doprint(expr)}"]
    lines = []
    for start in range(0, len(terms), SUM_TERMS_PER_LINE):
        part = printer.doprint(sympy.Add(*terms[start : start + SUM_TERMS_PER_LINE]))
        lines.append(f"{name} = {part}" if start == 0 else f"{name} = {name} + ({part})")
    return lines


def numpy_kernel_module(eq: Equations) -> str:
    """Source of the numpy kernel of one model variant: ``constants(p)`` (the per-run
    constants from the parameters, in PARAMETERS order), ``accelerations(y, k)`` (the
    N rows of q'' for the state rows y = q1..qN, v1..vN) and ``energy(y, p)``."""
    printer = _printer("numpy")
    ke = KernelExpressions(eq)
    n = ke.n
    params = ke.parameters
    names = ke.constant_names + ke.solve_names
    out = [*_HEADER, f"N_DOF = {n}", f"PARAMETERS = {tuple(params)!r}", f"CONSTANTS = {tuple(names)!r}", ""]
    inverse = ke.rest_inverse
    pivots = [*inverse.pivots, *inverse.checks] if inverse is not None else []
    rest = ([ke.determinant_floor(), ke.rest_upper[0]] if n == 2 else ke.rest_upper) if ke.floor_names else []
    lines, values = _cse_lines([definition for _, definition in ke.constants] + pivots + rest, printer, "c")
    values, pivots, rest = (
        values[: len(ke.constants)], values[len(ke.constants) : len(ke.constants) + len(pivots)],
        values[len(ke.constants) + len(pivots) :],
    )  # fmt: skip
    out.append("def constants(p):")
    out.append("    " + (_unpack(params, "p") or "pass"))
    out.append(_indent(lines))
    if n == 2 and ke.floor_names:  # NaN where M0 is not positive definite
        out.append(f"    pf0 = numpy.where(({rest[1]} > 0.0) & ({rest[0]} > 0.0), {rest[0]}, numpy.nan)")
        values = values + ["pf0"]
    elif ke.floor_names:  # MASS_PIVOT_FLOOR x the pivots of M0, numerically
        out.append(f"    floors = rest_pivot_floors([{', '.join(rest)}], {n}, MASS_PIVOT_FLOOR)")
        values = values + [f"floors[{k}]" for k in range(n)]
    if inverse is not None:  # alpha = M0^-1 in closed form: its diagonal, its superdiagonal
        count = len(inverse.pivots)
        reciprocals = f"positive_reciprocals([{', '.join(pivots[:count])}], [{', '.join(pivots[count:])}])"
        out.append("    " + _unpack([str(s) for s in inverse.symbols], reciprocals))
        lines, alpha = _cse_lines([*inverse.diagonal, *inverse.upper], printer, "s")
        out.append(_indent(lines))
        values = values + alpha
    out.append(f"    return ({', '.join(values)}{',' if len(values) == 1 else ''})")
    out.append("")
    lines, mass, forcing, trig = _rate_lines(ke, printer)
    out.append("def accelerations(y, k):")
    out.append("    " + _unpack(ke.state, "y"))
    if names:
        out.append("    " + _unpack(names, "k"))
    out.append("    size = y[0].shape")
    out.append(_indent(lines))
    out.append(f"    f = [full(value, size) for value in ({', '.join(forcing)},)]")
    if ke.structured:
        diagonal, upper = ke.alpha_names[:n], ke.alpha_names[n:]
        out.append(f"    trig = [full(value, size) for value in ({', '.join(trig)},)]")
        out.append(f"    return solve_cosine([{', '.join(diagonal)}], [{', '.join(upper)}], trig[:{n}], trig[{n}:], f)")
    elif ke.quadratic is not None:
        floors = ", ".join(ke.floors).replace("math.", "numpy.")
        diagonal, rows = ", ".join(mass[:n]), ", ".join(mass[n:])
        out.append(f"    return solve_quadratic([{diagonal}], [{rows}], [{floors}], [{', '.join(ke.state[:n])}], f)")
    elif n == 1:
        out.append(f"    m00 = full({mass[0]}, size)")
        out.append("    return [numpy.where(m00 > 0.0, f[0] / m00, numpy.nan)]")
    elif n == 2:
        out.append(f"    m00, m01, m11 = {mass[0]}, {mass[1]}, {mass[2]}")
        out.append("    det = m00 * m11 - m01 * m01")
        floor = ke.floors[0].replace("math.", "numpy.")
        out.append(f"    valid = (det > {floor}) | (({floor} > 0.0) & (det > MASS_PIVOT_FLOOR * m00 * m11))")
        out.append("    r = numpy.where(valid, 1.0 / det, numpy.nan)")
        out.append("    return [full((m11 * f[0] - m01 * f[1]) * r, size), full((m00 * f[1] - m01 * f[0]) * r, size)]")
    else:
        out.append(f"    upper = [{', '.join(mass)}]")
        floors = ", ".join(ke.floors).replace("math.", "numpy.")
        out.append(f"    return solve_batch(upper, f, {n}, size, [{floors}], MASS_PIVOT_FLOOR)")
    out.append("")
    replacements, (reduced,) = sympy.cse([eq.energy], symbols=sympy.numbered_symbols("x"), optimizations="basic")
    lines = [line for symbol, value in replacements for line in _sum_lines(str(symbol), value, printer)]
    out.append("def energy(y, p):")
    out.append("    " + _unpack(ke.state, "y"))
    out.append("    " + _unpack(params, "p"))
    out.append(_indent(lines + _sum_lines("total", reduced, printer)))
    out.append("    return full(total, y[0].shape)")
    return "\n".join(out) + "\n"


def linear_module(lin: Linearisation, parameters: Sequence[str]) -> str:
    """Source of ``linear(p, size)``: (M0, C, S, K) as (size, N, N) arrays for the
    parameter arrays p: mass, damping, stiffness with its circulatory part, and the
    symmetric stiffness alone."""
    printer = _printer("numpy")
    n = lin.mass.shape[0]
    blocks = [lin.mass, lin.damping, lin.total_stiffness, lin.stiffness]
    flat = [m[i, j] for m in blocks for i in range(n) for j in range(n)]
    lines, values = _cse_lines(flat, printer)
    out = [*_HEADER, f"N_DOF = {n}", f"PARAMETERS = {tuple(parameters)!r}", ""]
    out.append("def linear(p, size):")
    out.append("    " + _unpack(parameters, "p"))
    out.append(_indent(lines))
    out.append(f"    return matrices([{', '.join(values)}], {n}, size)")
    return "\n".join(out) + "\n"


def taylor_module(eq: Equations, pieces: TaylorPieces) -> str:
    """Source of ``taylor(y, p)`` (see ``_taylor_functions``)."""
    printer = _printer("scalar")
    return "\n".join([*_HEADER, *_taylor_functions(eq, pieces, printer)]) + "\n"


def _taylor_functions(eq: Equations, pieces: TaylorPieces, printer) -> list[str]:
    """taylor(y, p): the Taylor pieces of M (orders 1, 2) and F (orders 1, 2, 3) at
    one state y (complex allowed) and one parameter point p (floats)."""
    n = eq.lagrangian.n_dof
    state = [str(s) for s in eq.state]
    params = list(eq.lagrangian.parameters)
    flat = [pieces.mass[k][i, j] for k in (1, 2) for i in range(n) for j in range(n)]
    flat += [pieces.forcing[k][i] for k in (1, 2, 3) for i in range(n)]
    lines, values = _cse_lines(flat, printer)
    return [
        "def taylor(y, p):",
        '    """([M1, M2], [F1, F2, F3]) at the state y: nested lists (N x N, N)."""',
        "    " + _unpack(state, "y"),
        "    " + _unpack(params, "p"),
        _indent(lines),
        f"    values = [{', '.join(values)}]",
        f"    n = {n}",
        "    mass = [[values[k * n * n + i * n:k * n * n + (i + 1) * n] for i in range(n)] for k in range(2)]",
        "    base = 2 * n * n",
        "    force = [values[base + k * n:base + (k + 1) * n] for k in range(3)]",
        "    return mass, force",
        "",
    ]


def numba_rate(eq: Equations) -> tuple[str, str, int]:
    """Numba source of the per-lane rate and constants functions for the fused kernel:

    ``lane_constants(p, w, lane, row)``: the per-run constants into w[row + i, lane];
    ``rate(w, lane, src, dst, konst, scratch)``: q'' of the state in rows src.. of
    lane ``lane`` into rows dst.. (N of them), with the constants in rows konst..

    Returns (source, the constants' names joined, their count).
    """
    printer = _printer("scalar")
    ke = KernelExpressions(eq)
    n = ke.n
    out: list[str] = []
    lines, values = _cse_lines([definition for _, definition in ke.constants], printer, "c")
    out.append("@numba.njit(inline='always')")
    out.append("def lane_constants(p, w, lane, row):")
    for index, name in enumerate(ke.parameters):
        out.append(f"    {name} = p[{index}]")
    out.append(_indent(lines))
    for index, value in enumerate(values):
        out.append(f"    w[row + {index}, lane] = {value}")
    if ke.rest_inverse is not None:
        out += _rest_inverse_lines(ke.rest_inverse, printer, len(values))
    if ke.floor_names:
        out += _rest_floor_lines(ke, printer, len(values))
    out.append("    return None")
    out.append("")
    lines, mass, forcing, trig = _rate_lines(ke, _printer("lane"))
    names = ke.constant_names + ke.solve_names
    out.append("@numba.njit(inline='always')")
    out.append("def rate(w, lane, src, dst, konst, scratch):")
    for index, name in enumerate(ke.state):
        out.append(f"    {name} = w[src + {index}, lane]")
    for index, name in enumerate(names):
        out.append(f"    {name} = w[konst + {index}, lane]")
    out.append(_indent(lines))
    for i, value in enumerate(forcing):
        out.append(f"    f{i} = {value}")
    if ke.structured:
        for i in range(n):
            out.append(f"    tc{i} = {trig[i]}")
            out.append(f"    ts{i} = {trig[n + i]}")
        from pipeline.models.runtime import solve_cosine

        solve, results = traced_lines(
            solve_cosine, ke.alpha_names[:n], ke.alpha_names[n:], [f"tc{i}" for i in range(n)],
            [f"ts{i}" for i in range(n)], [f"f{i}" for i in range(n)],
        )  # fmt: skip
        out.append(_indent(solve))
        for i, name in enumerate(results):
            out.append(f"    w[dst + {i}, lane] = {name}")
    elif ke.quadratic is not None:
        names = [f"sd{i}" for i in range(n)] + [f"sr{i}" for i in range(1, n)]
        out += [f"    {name} = {value}" for name, value in zip(names, mass, strict=True)]
        from pipeline.models.runtime import solve_quadratic

        solve, results = traced_lines(
            functools.partial(solve_quadratic, reciprocal=_traced_reciprocal), names[:n], names[n:],
            list(ke.floors), ke.state[:n], [f"f{i}" for i in range(n)],
        )  # fmt: skip
        out.append(_indent(solve))
        for i, name in enumerate(results):
            out.append(f"    w[dst + {i}, lane] = {name}")
    elif n == 1:
        out.append(f"    m00 = {mass[0]}")
        out.append("    w[dst, lane] = f0 / m00 if m00 > 0.0 else math.nan")
    elif n == 2:
        out.append(f"    m00 = {mass[0]}")
        out.append(f"    m01 = {mass[1]}")
        out.append(f"    m11 = {mass[2]}")
        out.append("    det = m00 * m11 - m01 * m01")
        floor = ke.floors[0]
        out.append(f"    valid = (det > {floor}) | (({floor} > 0.0) & (det > {MASS_PIVOT_FLOOR!r} * m00 * m11))")
        out.append("    r = 1.0 / det if valid else math.nan")
        out.append("    w[dst, lane] = (m11 * f0 - m01 * f1) * r")
        out.append("    w[dst + 1, lane] = (m00 * f1 - m01 * f0) * r")
    else:
        for i in range(n):
            for j in range(i, n):
                out.append(f"    scratch[{i}, {j}] = {mass[ke.mass_index(i, j)]}")
            out.append(f"    scratch[{i}, {n}] = f{i}")
        out.append(f"    ldl_solve(scratch, {n}, ({', '.join(ke.floors)},))")
        out.append(f"    for i in range({n}):")
        out.append(f"        w[dst + i, lane] = scratch[i, {n}]")
    out.append("    return None")
    out.append("")
    names = ke.constant_names + ke.solve_names
    text = "\n".join(out)
    if lane_trig.uses(text):
        text = lane_trig.source() + text
    return text, ", ".join(names), len(names)


def _rest_floor_lines(ke: KernelExpressions, printer, base: int) -> list[str]:
    """lane_constants lines: the dense solve's pivot floors into rows row + base..
    (the order of ``floor_names``): MASS_PIVOT_FLOOR x det M0 for N = 2, else
    MASS_PIVOT_FLOOR x each LDL^T pivot of M0 (numerically, without pivoting; NaN
    where M0 is not positive definite, so that every state's solve fails). Once per
    run and lane."""
    n = ke.n
    if n == 2:
        lines, (value, m00) = _cse_lines([ke.determinant_floor(), ke.rest_upper[0]], printer, "r")
        return [_indent(lines), f"    w[row + {base}, lane] = {value} if {m00} > 0.0 and {value} > 0.0 else math.nan"]
    lines, values = _cse_lines(ke.rest_upper, printer, "r")
    out = [_indent(lines), f"    rest = np.empty(({n}, {n}))"]
    k = 0
    for i in range(n):
        for j in range(i, n):
            out.append(f"    rest[{i}, {j}] = {values[k]}")
            k += 1
    out += [
        f"    for k in range({n}):",
        "        pivot = rest[k, k]",
        "        pivot = pivot if pivot > 0.0 else math.nan",
        f"        w[row + {base} + k, lane] = {MASS_PIVOT_FLOOR!r} * pivot",
        f"        for i in range(k + 1, {n}):",
        "            t = rest[k, i] / pivot",
        f"            for j in range(i, {n}):",
        "                rest[i, j] -= t * rest[k, j]",
    ]
    return out


def _rest_inverse_lines(inverse: RestInverse, printer, base: int) -> list[str]:
    """lane_constants lines: alpha = M0^-1 from its closed form (``rest_inverse``), its
    diagonal and superdiagonal into rows row + base.. (the order of ``alpha_names``);
    NaN for all of them where M0 is not positive definite (a pivot or check <= 0, or
    NaN: no division is done there). Once per run and lane."""
    count = len(inverse.pivots)
    lines, values = _cse_lines([*inverse.pivots, *inverse.checks], printer, "r")
    out = [_indent(lines), "    rest_ok = True"]
    for value, expr in zip(values, [*inverse.pivots, *inverse.checks], strict=True):
        if not (expr.is_Number and expr > 0):  # a positive number needs no check
            out.append(f"    rest_ok = rest_ok and {value} > 0.0")
    for symbol, value in zip(inverse.symbols, values[:count], strict=True):
        out.append(f"    {symbol} = 1.0 / ({value}) if rest_ok else math.nan")
    lines, alpha = _cse_lines([*inverse.diagonal, *inverse.upper], printer, "s")
    out.append(_indent(lines))
    out += [f"    w[row + {base + i}, lane] = {value}" for i, value in enumerate(alpha)]
    return out


#: The printer's run-time switches as this source sets them (``model.PRINTER_SETTINGS``:
#: code printed under other values is cached under another digest).
PRINTER_DEFAULTS = {
    "STRUCTURED_SOLVE_MIN": STRUCTURED_SOLVE_MIN,
    "QUADRATIC_SOLVE_MIN": QUADRATIC_SOLVE_MIN,
    "EXPAND_UNIT_TRIG": EXPAND_UNIT_TRIG,
    "STRUCTURED_FORCING_MIN": STRUCTURED_FORCING_MIN,
    "LANE_TRIG": LANE_TRIG,
}
