"""Floating-point operations of one generated RK4 step, counted two ways.

The bench reports the fraction of the machine's peak the kernels reach, so it needs
the work of a step. That work is counted from the code the kernels run, not from a
formula: ``step_source(model)`` prints one lane's RK4 step from the same generators
as the kernels (the model's lane code ``rate``, ``numba_codegen.stage_source`` and
``numba_codegen.weighted_update_lines``), and

* ``count_static(model)`` reads that source (Python's ``ast``): every binary +, -,
  *, / whose operands are not all compile-time constants is one operation, a
  product with the constant 1 is none (LLVM folds it), ``rate`` counts once per
  call; unary minus, abs, comparisons and selects are not counted;
* ``count_executed(model)`` runs the same source on ``CountingFloat`` values, which
  count the operations actually performed (the independent check, in the tests).

A fused multiply-add is two operations, as in the peak (``bench_peak``). What the
engine's observers add (escape test, dense output, maxima) is not counted: the
figure is the useful work of the step, the same for the bare kernel and the engine.
"""

from __future__ import annotations

import ast
import math
import re
import textwrap
import types

import numpy as np

from pipeline.bench_reference import BareLayout
from pipeline.engines import numba_codegen
from pipeline.engines.tableau import RK4, ButcherTableau
from pipeline.models import lane_trig

#: The operators counted (binary arithmetic).
COUNTED = (ast.Add, ast.Sub, ast.Mult, ast.Div)


def step_source(model, tableau: ButcherTableau = RK4) -> str:
    """Python source of ``one_step(w, scratch)``: one RK4 step of lane 0 of the block
    array ``w`` (rows as ``BareLayout``), printed by the kernels' own generators, and
    the model's lane code (``rate``, ``lane_constants``, ``ldl_solve`` for N >= 3)."""
    lane_code, n_constants = model.numba_source()
    n = model.n_dof
    layout = BareLayout(n, n_constants, tableau)
    scratch_arg = "scratch" if n >= 3 else "None"
    stages = numba_codegen.stage_source(layout, tableau, scratch_arg, single_site=False)
    update = numba_codegen.weighted_update_lines(layout, tableau, " " * 16)
    update += [f"                w[{r}, lane] = n{r}" for r in range(layout.dim)]
    body = textwrap.dedent("\n".join([*stages, "            for lane in range(active):", *update]))
    ldl = numba_codegen.ldl_source(n) if n >= 3 else ""
    return "\n".join(
        [
            "import math",
            lane_code,
            ldl,
            "def one_step(w, scratch):",
            "    active = 1",
            "    ZERO = 0",  # the int64 0 the kernels add to row indices (numba_codegen.stage_source)
            textwrap.indent(body, "    "),
        ]
    )


def layout_of(model, tableau: ButcherTableau = RK4) -> BareLayout:
    return BareLayout(model.n_dof, model.numba_source()[1], tableau)


class _Counter(ast.NodeVisitor):
    """Operations of one function body, with constant names folded."""

    def __init__(self, calls: dict[str, int], values: dict[str, object]):
        self.ops = 0
        self.constants: set[str] = set()
        self.calls = calls  # operations of a called function, by name
        self.values = values  # names bound to a literal, and its value

    def constant(self, node: ast.AST) -> bool:
        if isinstance(node, ast.Constant):
            return True
        if isinstance(node, ast.Name):
            return node.id in self.constants
        if isinstance(node, ast.UnaryOp):
            return self.constant(node.operand)
        if isinstance(node, ast.BinOp):
            return self.constant(node.left) and self.constant(node.right)
        return False

    @staticmethod
    def one(node: ast.AST) -> bool:
        return isinstance(node, ast.Constant) and node.value == 1

    def visit_Assign(self, node: ast.Assign) -> None:
        self.visit(node.value)
        for target in node.targets:
            if isinstance(target, ast.Name):
                (self.constants.add if self.constant(node.value) else self.constants.discard)(target.id)

    def visit_BinOp(self, node: ast.BinOp) -> None:
        self.generic_visit(node)
        if not isinstance(node.op, COUNTED) or self.constant(node):
            return
        if isinstance(node.op, ast.Mult) and (self.folded_one(node.left) or self.folded_one(node.right)):
            return
        self.ops += 1

    def folded_one(self, node: ast.AST) -> bool:
        return self.one(node) or (isinstance(node, ast.Name) and self.values.get(node.id) == 1)

    def visit_Subscript(self, node: ast.Subscript) -> None:
        self.visit(node.value)  # the index arithmetic is integer work, not counted

    def visit_Call(self, node: ast.Call) -> None:
        self.generic_visit(node)
        name = node.func.id if isinstance(node.func, ast.Name) else None
        self.ops += self.calls.get(name, 0)


def _function_ops(tree: ast.Module, name: str, calls: dict[str, int]) -> int:
    function = next(node for node in tree.body if isinstance(node, ast.FunctionDef) and node.name == name)
    values = {
        node.targets[0].id: node.value.value
        for node in ast.walk(function)
        if isinstance(node, ast.Assign)
        and isinstance(node.targets[0], ast.Name)
        and isinstance(node.value, ast.Constant)
    }
    counter = _Counter(calls, values)
    for statement in function.body:
        counter.visit(statement)
    return counter.ops


def count_static(model, tableau: ButcherTableau = RK4) -> int:
    """Operations of one RK4 step of one trajectory, read from ``step_source``
    (straight-line code: valid while the LDL^T solve is unrolled, N <= LDL_UNROLL_MAX)."""
    tree = ast.parse(step_source(model, tableau))
    calls = _lane_function_ops(tree)
    if model.n_dof >= 3:
        calls["ldl_solve"] = _function_ops(tree, "ldl_solve", {})
    calls["rate"] = _function_ops(tree, "rate", calls)
    return _function_ops(tree, "one_step", calls)


def _lane_function_ops(tree: ast.Module) -> dict[str, int]:
    """Operations of each ``lane_trig`` function the lane code defines (straight-line
    code: both polynomials are evaluated at every call)."""
    defined = {node.name for node in tree.body if isinstance(node, ast.FunctionDef)}
    return {name: _function_ops(tree, name, {}) for name in lane_trig.FUNCTIONS.values() if name in defined}


class CountingFloat(float):
    """A float whose arithmetic with other numbers is counted in ``CountingFloat.ops``
    (a product with exactly 1 is not: the compiler folds it)."""

    ops = 0

    def _result(self, value: float) -> CountingFloat:
        CountingFloat.ops += 1
        return CountingFloat(value)

    def __add__(self, other):
        return self._result(float(self) + float(other))

    __radd__ = __add__

    def __sub__(self, other):
        return self._result(float(self) - float(other))

    def __rsub__(self, other):
        return self._result(float(other) - float(self))

    def __mul__(self, other):
        if not isinstance(other, CountingFloat) and other == 1:
            return self
        return self._result(float(self) * float(other))

    __rmul__ = __mul__

    def __truediv__(self, other):
        return self._result(float(self) / float(other))

    def __rtruediv__(self, other):
        return self._result(float(other) / float(self))

    def __neg__(self):
        return CountingFloat(-float(self))

    def __abs__(self):
        return CountingFloat(abs(float(self)))


def _fake_numba() -> types.ModuleType:
    """A stand-in for numba whose njit leaves functions as they are."""
    module = types.ModuleType("numba")
    module.njit = lambda *args, **kwargs: lambda f: f  # type: ignore[attr-defined]
    return module


def _counting_math() -> types.ModuleType:
    """``math`` whose functions return CountingFloat (a sin or cos is not counted as
    an operation, but what is computed from it is)."""
    module = types.ModuleType("math")
    for name in dir(math):
        value = getattr(math, name)
        if callable(value):
            value = (lambda f: lambda *args: CountingFloat(f(*args)))(value)
        setattr(module, name, value)
    return module


class _CountingNumpy:
    """numpy whose ``floor`` returns CountingFloat (not counted, like a math function;
    what is computed from it is), everything else numpy's own."""

    def __getattr__(self, name: str):
        return getattr(np, name)

    @staticmethod
    def floor(x):
        return CountingFloat(math.floor(x))


def counting_numpy() -> _CountingNumpy:
    """The ``np`` for lane code run on CountingFloat (``lane_trig`` calls np.floor)."""
    return _CountingNumpy()


def count_executed(model, tableau: ButcherTableau = RK4, seed: int = 0) -> int:
    """Operations performed by one RK4 step of one trajectory (``step_source`` run in
    Python on ``CountingFloat`` values at a random small state, default parameters)."""
    namespace: dict[str, object] = {"numba": _fake_numba(), "np": counting_numpy()}
    source = step_source(model, tableau).replace("import math\n", "", 1)
    namespace["math"] = _counting_math()
    exec(compile(source, f"<{model.key} step>", "exec"), namespace)
    layout = layout_of(model, tableau)
    w = np.empty((layout.fields, 1), dtype=object)
    rng = np.random.default_rng(seed)
    for row in range(layout.fields):
        w[row, 0] = float(rng.uniform(-0.1, 0.1))
    params = np.array([np.ravel(v)[0] for v in model.batch(n=1).arrays(model.parameter_names)], dtype=float)
    namespace["lane_constants"](params, w, 0, layout.rows["KON"])
    w[layout.rows["DT"], 0] = 0.01
    for row in range(layout.fields):
        w[row, 0] = CountingFloat(w[row, 0])
    n = model.n_dof
    scratch = np.empty((n, n + 1), dtype=object) if n >= 3 else None
    CountingFloat.ops = 0
    namespace["one_step"](w, scratch)
    return CountingFloat.ops


#: The parts of one rate evaluation that ``rate_breakdown`` counts, by what the
#: printed lane code assigns: the trigonometric arguments u_j, the common
#: subexpressions x_j (shared by M and F), the forcing f_i, the mass matrix entries
#: (scratch[i, j], or m00.. for N <= 2) and the solve (LDL^T, or the 2x2 inverse);
#: and ``trig``, the arithmetic of the ``lane_trig`` sines and cosines called.
RATE_PARTS = ("units", "shared", "forcing", "mass", "solve", "trig")
#: The math functions counted as transcendental calls: a libm call (not in the
#: operation counts: without a vector math library each is a scalar call of some
#: 20-40 flops' time), or a ``lane_trig`` function (whose arithmetic is ``trig``).
TRANSCENDENTAL = ("sin", "cos", "tan", "exp", "log", "sqrt", "atan2")


def _part(target: ast.AST, n: int) -> str:
    if isinstance(target, ast.Subscript):  # scratch[i, j] (mass, j < n; forcing, j = n) or w[...] (output)
        index = target.slice
        if isinstance(target.value, ast.Name) and target.value.id == "scratch" and isinstance(index, ast.Tuple):
            column = index.elts[1]
            return "mass" if isinstance(column, ast.Constant) and column.value < n else "forcing"
        return "solve"
    name = target.id if isinstance(target, ast.Name) else ""
    if name.startswith("u"):
        return "units"
    if name.startswith("x"):
        return "shared"
    if (name.startswith("f") and name[1:].isdigit()) or re.fullmatch(r"_*p[sz]\d+_\d+", name):
        return "forcing"  # f_i, or a pair sum's prefix and suffix sums (codegen.pair_sum_program)
    if name.startswith("m") and name[1:].isdigit():
        return "mass"
    return "solve"  # det, r (the 2x2 inverse)


def _solve_ops(n: int) -> int:
    """Operations of one ``ldl_solve`` of size n, executed on CountingFloat values (the
    unrolled and the looped forms alike) for a random symmetric positive definite M."""
    # np.empty gives object arrays, so that the looped form's copies keep counting.
    counting_np = types.SimpleNamespace(empty=lambda shape: np.empty(shape, dtype=object))
    namespace: dict[str, object] = {"numba": _fake_numba(), "np": counting_np, "math": math}
    exec(compile(numba_codegen.ldl_source(n), f"<ldl {n}>", "exec"), namespace)
    rng = np.random.default_rng(n)
    root = rng.uniform(-1, 1, (n, n))
    scratch = np.empty((n, n + 1), dtype=object)
    spd = root @ root.T + n * np.eye(n)
    for i in range(n):
        for j in range(n + 1):
            scratch[i, j] = CountingFloat(spd[i, j] if j < n else rng.uniform(-1, 1))
    CountingFloat.ops = 0
    namespace["ldl_solve"](scratch, n, (0.0,) * n)
    return CountingFloat.ops


def rate_breakdown(model) -> dict[str, int]:
    """Where one evaluation of the model's generated rate spends its operations:
    RATE_PARTS counted from the printed lane code (``ast``, constants folded as in
    ``count_static``), the solve executed (``_solve_ops``), and ``transcendental``:
    the calls of TRANSCENDENTAL functions per evaluation. ``rate`` is the sum of the
    parts (one evaluation; an RK4 step makes four)."""
    lane_code, _ = model.numba_source()
    n = model.n_dof
    tree = ast.parse(lane_code)
    function = next(node for node in tree.body if isinstance(node, ast.FunctionDef) and node.name == "rate")
    counts = dict.fromkeys(RATE_PARTS, 0)
    counts["transcendental"] = 0
    values = {
        node.targets[0].id: node.value.value
        for node in function.body
        if isinstance(node, ast.Assign)
        and isinstance(node.targets[0], ast.Name)
        and isinstance(node.value, ast.Constant)
    }
    lane_functions = _lane_function_ops(tree)
    counter = _Counter(lane_functions, values)  # one counter: names bound to constants fold as in count_static
    for statement in function.body:
        if not isinstance(statement, ast.Assign):
            continue
        target = statement.targets[0]
        before = counter.ops
        counter.visit(statement)
        called = [node.func for node in ast.walk(statement.value) if isinstance(node, ast.Call)]
        trig = sum(lane_functions.get(f.id, 0) for f in called if isinstance(f, ast.Name))
        counts["trig"] += trig
        counts[_part(target, n)] += counter.ops - before - trig
        counts["transcendental"] += sum(
            2 if isinstance(f, ast.Name) and f.id == lane_trig.FUNCTIONS["sincos"] else 1  # a sine and a cosine
            for f in called
            if (isinstance(f, ast.Attribute) and f.attr in TRANSCENDENTAL)
            or (isinstance(f, ast.Name) and f.id in lane_functions)
        )
    if "ldl_solve(" in lane_code:  # the dense solve (not the structured one, printed inline)
        counts["solve"] += _solve_ops(n)
    counts["rate"] = sum(counts[part] for part in RATE_PARTS)
    return counts


def structured_solve_ops(n: int) -> int:
    """Operations of one O(N) chain solve (``pipeline.models.runtime.solve_cosine``:
    from cos q_i, sin q_i and F, without forming M), executed on CountingFloat values
    at a random state with the lumped column's alpha = M0^-1 (per-run constants, not
    counted); to compare with the dense ``mass`` + ``solve`` parts of
    ``rate_breakdown`` (N >= 2)."""
    from pipeline.models.runtime import solve_cosine

    rng = np.random.default_rng(n)
    reciprocal = 1.0 / np.where(np.arange(1, n + 1) < n, 2.0, 1.0)  # 1 / m_i
    # alpha = D^T diag(1/m) D (no tip inertia): alpha_ii = 1/m_i + 1/m_i-1, alpha_i,i+1 = -1/m_i.
    diagonal, upper = reciprocal + np.concatenate([[0.0], reciprocal[:-1]]), -reciprocal[:-1]
    q = rng.uniform(-0.5, 0.5, n)
    values = [list(map(CountingFloat, v)) for v in (diagonal, upper, np.cos(q), np.sin(q), rng.uniform(-1, 1, n))]
    CountingFloat.ops = 0
    solve_cosine(*values)
    return CountingFloat.ops
