"""Long sums are printed over several lines (``codegen._sum_lines``): one line of a few
thousand terms exceeds the recursion limit of Python's compiler."""

from __future__ import annotations

import sympy

from pipeline.models import codegen


def test_a_long_sum_is_printed_as_a_running_sum_that_compiles():
    x = sympy.symbols("x0:1000", real=True)
    expr = sympy.Add(*[k * x[k] * x[(k + 1) % 1000] for k in range(1000)])
    lines = codegen._sum_lines("total", expr, codegen._printer("numpy"))
    assert len(lines) == -(-1000 // codegen.SUM_TERMS_PER_LINE)
    namespace = {f"x{k}": 1.0 / (k + 1) for k in range(1000)}
    exec(compile("\n".join(lines), "<sum>", "exec"), namespace)
    want = sum(k / ((k + 1) * ((k + 1) % 1000 + 1)) for k in range(1000))
    assert abs(namespace["total"] - want) <= 1e-12 * abs(want)
    assert codegen._sum_lines("y", x[0] + x[1], codegen._printer("numpy")) == ["y = x0 + x1"]
