"""Source code printed from the derived equations: numpy functions and numba lane code.

Nothing here is hand-written physics: every function body is printed by sympy from
``pipeline.models.derive``. Two printing steps make the code fast:

* parameter-only products are hoisted into per-run constants (``constants``), so
  that a kernel forms lam c, mu beta, ... once per run, not at every stage;
* the expressions are printed from the derivation's compact forms (the linear
  trigonometric arguments u_j = q1 - q2, ... as units, ``derive``), and each
  polynomial in the state is factored greedily, Horner-like, on its most common
  state factor (``factor_state``: u (k0 + k1 u^2 - v2^2) + q1 (k2 + k3 q1^2) + ...);
* common subexpressions (``sympy.cse``) are computed once per evaluation;
* a sine or cosine of a unit q_a - q_b is printed from sin q_a, cos q_a, sin q_b,
  cos q_b by the angle-sum formula when the code computes those anyway
  (``expand_unit_trig``: the exact chain's follower force, 3N - 1 -> 2N libm calls).

The mass matrix is solved numerically, never inverted symbolically: for N <= 2 by
the closed-form 2x2 inverse (printed), for larger N by a batched dense solve
(numpy) or an in-place LDL^T factorisation per lane (numba; M is symmetric
positive definite for a valid state), O(N^3) per evaluation. A mass matrix of the
chain's structure, M_ij(q) = M0_ij cos(q_i - q_j) with M0 = M(0) and M0^-1
tridiagonal (the exact chain; ``has_cosine_structure`` checks the first on the
derived equations, ``runtime.rest_inverse`` the second on each run's numbers), can
be solved in O(N) (``runtime.solve_cosine``, printed for numba by tracing it,
``traced_lines``) without forming M, from N = STRUCTURED_SOLVE_MIN links on. It is
off by default (STRUCTURED_SOLVE_MIN None): alpha = M0^-1 is computed by inverting
M0 numerically, which loses cond(M0) of accuracy (a heavy tip, tip_mass 1e3 at N = 5:
1e-8 against the dense solve's 1e-12, and from tip_mass 1e4-1e6 the computed
inverse is no longer tridiagonal to the check's tolerance); alpha in closed form
from the masses is what would make it safe to switch on.

Where the mass matrix stops being positive definite the model means nothing (the
cubic truncation's M(q) turns singular at large angle differences, near
|q1 - q2| = sqrt(2 (1 + sqrt 3)) = 2.34 rad for the two-bar column): every elimination pivot must stay
above ``MASS_PIVOT_FLOOR`` times its diagonal entry, else the accelerations are NaN
and the engines report the run as escaped (divergent). A step that jumps across the
singular set meets a negative pivot, so it cannot slip through. The exact models
never get there (their M is a Gram matrix, positive definite for every state).
"""

from __future__ import annotations

from collections.abc import Sequence

import sympy
from sympy.printing.numpy import NumPyPrinter
from sympy.printing.pycode import PythonCodePrinter

from pipeline.models.derive import Equations, Linearisation, TaylorPieces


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


def _printer(kind: str):
    if kind == "numpy":
        return _NumpyPrinter({"fully_qualified_modules": True, "allow_unknown_functions": False})
    return _ScalarPrinter({"fully_qualified_modules": True, "allow_unknown_functions": False})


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
    replacements, reduced = sympy.cse(ke.mass + ke.forcing + ke.trig, symbols=sympy.numbered_symbols("x"),
                                      optimizations="basic")  # fmt: skip
    return list(ke.units) + list(replacements), list(reduced)


def _rate_lines(ke: KernelExpressions, printer) -> tuple[list[str], list[str], list[str], list[str]]:
    """Printed assignments, mass entries (upper triangle), forcing and (structured
    only) cos q_i, sin q_i of the rate."""
    replacements, reduced = rate_program(ke)
    lines = [f"{symbol} = {printer.doprint(value)}" for symbol, value in replacements]
    values = [printer.doprint(e) for e in reduced]
    m, f = len(ke.mass), len(ke.forcing)
    return lines, values[:m], values[m : m + f], values[m + f :]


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


#: From this many links on, a mass matrix of the chain's structure would be solved in
#: O(N) (``runtime.solve_cosine``, 29 N - 27 operations, M not formed) instead of
#: formed and factored (LDL^T, n^3/3 + O(n^2), and N (N + 1) / 2 entries of about six
#: operations each): the operation counts of ``bench_flops`` cross between N = 4
#: (89 vs 86) and N = 5 (118 vs 145), so 5 where it is switched on; measured 1.95x at
#: N = 20 and 5.9x at N = 40. None: off (see the module docstring: its M0^-1 is not
#: accurate enough for heavy tips yet). Not part of the models' cache digest: a
#: process that changes it must not use the shared cache (the tests print directly).
STRUCTURED_SOLVE_MIN: int | None = None
#: Where a test or the bench switches the structured solve on.
STRUCTURED_SOLVE_CROSSOVER = 5


def has_cosine_structure(eq: Equations) -> bool:
    """Whether every entry of the derived mass matrix is M0_ij cos(q_i - q_j), M0 the
    mass matrix at q = 0 (checked symbolically with the angle-sum formula)."""
    q = eq.lagrangian.coordinates
    at_rest = {x: 0 for x in q}
    for i in range(len(q)):
        for j in range(i, len(q)):
            entry = eq.mass[i, j]
            rest = sympy.expand(entry.subs(at_rest))
            if sympy.expand(sympy.expand_trig(entry - rest * sympy.cos(q[i] - q[j]))) != 0:
                return False
    return True


#: Parameter points at which M0^-1 must be tridiagonal for the structured solve
#: (every parameter at each of these values): a structure of the model, checked on
#: numbers at generation; ``runtime.rest_inverse`` checks every run's again (numpy).
STRUCTURE_CHECK_VALUES = (0.37, 1.9)


def _tridiagonal_at_rest(eq: Equations) -> bool:
    """Whether M0^-1 is tridiagonal at the STRUCTURE_CHECK_VALUES parameter points."""
    import numpy as np

    from pipeline.models.runtime import rest_inverse

    q = eq.lagrangian.coordinates
    n = len(q)
    rest = eq.mass.subs({x: 0 for x in q})
    symbols = list(eq.lagrangian.parameters.values())
    for value in STRUCTURE_CHECK_VALUES:
        numbers = np.array(rest.subs({symbol: value for symbol in symbols}), dtype=float)
        try:
            rest_inverse([numbers[i, j] for i in range(n) for j in range(i, n)], n)
        except (ValueError, np.linalg.LinAlgError):
            return False
    return True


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


class KernelExpressions:
    """The accelerations' ingredients after hoisting: per-run constants k_i (from the
    parameters), the mass matrix (upper triangle) and forcing in the state and k.
    With the chain's structure (``structured``) the mass matrix is not formed: its
    rest values M0 (``rest_mass``, in the parameters) and cos q_i, sin q_i (``trig``)
    are what the O(N) solve needs."""

    def __init__(self, eq: Equations):
        lagrangian = eq.lagrangian
        self.n = lagrangian.n_dof
        self.state = [str(s) for s in eq.state]
        self.parameters = list(lagrangian.parameters)
        n = self.n
        mass = eq.mass if eq.compact_mass is None else eq.compact_mass
        forcing = list(eq.forcing if eq.compact_forcing is None else eq.compact_forcing)
        upper = [mass[i, j] for i in range(n) for j in range(i, n)]
        arguments = list(eq.arguments)
        if EXPAND_UNIT_TRIG and arguments:
            rewritten = expand_unit_trig(upper + forcing, arguments)
            upper, forcing = rewritten[: len(upper)], rewritten[len(upper) :]
            used = set().union(*(e.free_symbols for e in rewritten))
            arguments = [(symbol, form) for symbol, form in arguments if symbol in used]
        q = lagrangian.coordinates
        self.structured = (
            STRUCTURED_SOLVE_MIN is not None
            and n >= STRUCTURED_SOLVE_MIN
            and has_cosine_structure(eq)
            and _tridiagonal_at_rest(eq)
        )
        self.rest_mass: list[sympy.Expr] = []
        self.trig: list[sympy.Expr] = []
        if self.structured:
            at_rest = {x: 0 for x in q}
            self.rest_mass = [sympy.expand(eq.mass[i, j].subs(at_rest)) for i in range(n) for j in range(i, n)]
            self.trig = [sympy.cos(x) for x in q] + [sympy.sin(x) for x in q]
            upper = []
            used = set().union(*(e.free_symbols for e in forcing))
            arguments = [(symbol, form) for symbol, form in arguments if symbol in used]
        forms = [form for _, form in arguments]
        exprs, self.constants = hoist_constants(forms + upper + list(forcing), list(lagrangian.parameters.values()))
        konst = {symbol for symbol, _ in self.constants}
        #: (u_j, its definition in the state and the constants), computed first.
        self.units = [(symbol, expr) for (symbol, _), expr in zip(arguments, exprs, strict=False)]
        exprs = [factor_state(e, konst) for e in exprs[len(forms) :]]
        self.mass = exprs[: len(upper)]
        self.forcing = exprs[len(upper) :]
        self.constant_names = [str(symbol) for symbol, _ in self.constants]
        #: The per-run constants of the structured solve: alpha_ii, then alpha_i,i+1.
        self.alpha_names = [f"ad{i}" for i in range(n)] + [f"au{i}" for i in range(n - 1)] if self.structured else []

    def program(self) -> tuple[list[tuple[sympy.Symbol, sympy.Expr]], list[sympy.Expr]]:
        """The rate as assignments (the u_j, then the common subexpressions) and the
        reduced mass (upper triangle) and forcing expressions after them."""
        return rate_program(self)

    def mass_index(self, i: int, j: int) -> int:
        i, j = min(i, j), max(i, j)
        return i * self.n - i * (i - 1) // 2 + (j - i)


#: Smallest admissible LDL^T pivot of M(q), relative to its diagonal entry (for two
#: links: 1 - m01^2 / (m00 m11)). Below it M is singular to working accuracy, or
#: indefinite, and the state outside the model's validity: NaN accelerations. Small
#: enough that no valid state of any admissible parameters comes near it (the
#: reference configuration of a 40-link chain with a tip mass 1e3 x a link's has
#: relative pivots of about 2e-3).
MASS_PIVOT_FLOOR = 1e-6

_HEADER = [
    '"""Generated from the model\'s Lagrangian by pipeline.models.codegen: do not edit."""',
    "import math",
    "import numpy",
    "from pipeline.models.runtime import full, matrices, rest_inverse, solve_batch, solve_cosine",
    "",
    f"MASS_PIVOT_FLOOR = {MASS_PIVOT_FLOOR!r}",
    "",
]


def numpy_kernel_module(eq: Equations) -> str:
    """Source of the numpy kernel of one model variant: ``constants(p)`` (the per-run
    constants from the parameters, in PARAMETERS order), ``accelerations(y, k)`` (the
    N rows of q'' for the state rows y = q1..qN, v1..vN) and ``energy(y, p)``."""
    printer = _printer("numpy")
    ke = KernelExpressions(eq)
    n = ke.n
    params = ke.parameters
    names = ke.constant_names + ke.alpha_names
    out = [*_HEADER, f"N_DOF = {n}", f"PARAMETERS = {tuple(params)!r}", f"CONSTANTS = {tuple(names)!r}", ""]
    lines, values = _cse_lines([definition for _, definition in ke.constants] + ke.rest_mass, printer, "c")
    values, rest = values[: len(ke.constants)], values[len(ke.constants) :]
    out.append("def constants(p):")
    out.append("    " + (_unpack(params, "p") or "pass"))
    out.append(_indent(lines))
    if ke.structured:  # then alpha = M0^-1: its diagonal and superdiagonal
        out.append(f"    return ({''.join(v + ', ' for v in values)}*rest_inverse([{', '.join(rest)}], {n}))")
    else:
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
    elif n == 1:
        out.append(f"    m00 = full({mass[0]}, size)")
        out.append("    return [numpy.where(m00 > 0.0, f[0] / m00, numpy.nan)]")
    elif n == 2:
        out.append(f"    m00, m01, m11 = {mass[0]}, {mass[1]}, {mass[2]}")
        out.append("    det = m00 * m11 - m01 * m01")
        out.append("    r = numpy.where(det > MASS_PIVOT_FLOOR * m00 * m11, 1.0 / det, numpy.nan)")
        out.append("    return [full((m11 * f[0] - m01 * f[1]) * r, size), full((m00 * f[1] - m01 * f[0]) * r, size)]")
    else:
        out.append(f"    upper = [{', '.join(mass)}]")
        out.append(f"    return solve_batch(upper, f, {n}, size, MASS_PIVOT_FLOOR)")
    out.append("")
    lines, values = _cse_lines([eq.energy], printer)
    out.append("def energy(y, p):")
    out.append("    " + _unpack(ke.state, "y"))
    out.append("    " + _unpack(params, "p"))
    out.append(_indent(lines))
    out.append(f"    return full({values[0]}, y[0].shape)")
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
    if ke.structured:
        out += _rest_inverse_lines(ke, printer, len(values))
    out.append("    return None")
    out.append("")
    lines, mass, forcing, trig = _rate_lines(ke, printer)
    names = ke.constant_names + ke.alpha_names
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
    elif n == 1:
        out.append(f"    m00 = {mass[0]}")
        out.append("    w[dst, lane] = f0 / m00 if m00 > 0.0 else math.nan")
    elif n == 2:
        out.append(f"    m00 = {mass[0]}")
        out.append(f"    m01 = {mass[1]}")
        out.append(f"    m11 = {mass[2]}")
        out.append("    det = m00 * m11 - m01 * m01")
        out.append(f"    r = 1.0 / det if det > {MASS_PIVOT_FLOOR!r} * m00 * m11 else math.nan")
        out.append("    w[dst, lane] = (m11 * f0 - m01 * f1) * r")
        out.append("    w[dst + 1, lane] = (m00 * f1 - m01 * f0) * r")
    else:
        for i in range(n):
            for j in range(i, n):
                out.append(f"    scratch[{i}, {j}] = {mass[ke.mass_index(i, j)]}")
            out.append(f"    scratch[{i}, {n}] = f{i}")
        out.append(f"    ldl_solve(scratch, {n})")
        out.append(f"    for i in range({n}):")
        out.append(f"        w[dst + i, lane] = scratch[i, {n}]")
    out.append("    return None")
    out.append("")
    names = ke.constant_names + ke.alpha_names
    return "\n".join(out), ", ".join(names), len(names)


def _rest_inverse_lines(ke: KernelExpressions, printer, base: int) -> list[str]:
    """lane_constants lines: M0 from the parameters, alpha = M0^-1 (Gauss-Jordan
    without pivoting: M0 is positive definite), its diagonal and superdiagonal into
    rows row + base.. (the order of ``alpha_names``). Once per run and lane."""
    n = ke.n
    lines, values = _cse_lines(ke.rest_mass, printer, "r")
    out = [_indent(lines), f"    rest = np.empty(({n}, {n}))"]
    k = 0
    for i in range(n):
        for j in range(i, n):
            out.append(f"    rest[{i}, {j}] = rest[{j}, {i}] = {values[k]}")
            k += 1
    out += [
        f"    inverse = np.eye({n})",
        f"    for col in range({n}):",
        "        r = 1.0 / rest[col, col]",
        f"        for j in range({n}):",
        "            rest[col, j] *= r",
        "            inverse[col, j] *= r",
        f"        for i in range({n}):",
        "            if i != col:",
        "                t = rest[i, col]",
        f"                for j in range({n}):",
        "                    rest[i, j] -= t * rest[col, j]",
        "                    inverse[i, j] -= t * inverse[col, j]",
        f"    for i in range({n}):",
        f"        w[row + {base} + i, lane] = inverse[i, i]",
        f"    for i in range({n - 1}):",
        f"        w[row + {base + n} + i, lane] = inverse[i, i + 1]",
    ]
    return out
