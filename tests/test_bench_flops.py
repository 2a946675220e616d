"""Where the generated rate spends its operations (``bench_flops.rate_breakdown``)."""

from __future__ import annotations

import types

import numpy as np
import pytest

from pipeline.bench_flops import (
    RATE_PARTS,
    CountingFloat,
    _counting_math,
    _solve_ops,
    count_executed,
    counting_numpy,
    layout_of,
    rate_breakdown,
    step_source,
)
from pipeline.engines import numba_codegen
from pipeline.engines.tableau import RK4
from pipeline.models import get_model


def _rate_executed(model) -> int:
    """Operations of one evaluation of the generated rate, executed on CountingFloat at a
    small state with the model's default constants (M positive definite: every pivot
    passes, so every operation of the solve is performed)."""
    namespace = {"numba": types.SimpleNamespace(njit=lambda *a, **k: lambda f: f), "np": counting_numpy(),
                 "math": _counting_math()}  # fmt: skip
    exec(step_source(model).replace("import math\n", "", 1), namespace)
    layout = layout_of(model)
    w = np.empty((layout.fields, 1), dtype=object)
    for row in range(layout.fields):
        w[row, 0] = 0.01 * (row + 1)
    params = np.array([np.ravel(v)[0] for v in model.batch(n=1).arrays(model.parameter_names)], dtype=float)
    namespace["lane_constants"](params, w, 0, layout.rows["KON"])
    for row in range(layout.fields):
        w[row, 0] = CountingFloat(w[row, 0])
    n = model.n_dof
    scratch = np.empty((n, n + 1), dtype=object) if n >= 3 else None
    CountingFloat.ops = 0
    namespace["rate"](w, 0, 0, layout.accel[0], layout.rows["KON"], scratch)
    return CountingFloat.ops


@pytest.mark.parametrize("key", [("ziegler", "cubic"), ("ziegler", "exact"), ("chain", "cubic", 4),
                                 ("chain", "exact", 4)])  # fmt: skip
def test_the_parts_add_up_to_the_executed_rate_and_four_make_a_step(key):
    model = get_model(*key)
    parts = rate_breakdown(model)
    assert parts["rate"] == sum(parts[p] for p in RATE_PARTS) == _rate_executed(model)
    assert parts["transcendental"] >= 0


def _tableau_overhead(model) -> int:
    return count_executed(model) - RK4.stages * rate_breakdown(model)["rate"]


def test_four_rates_and_the_tableaus_arithmetic_make_a_step():
    """An RK4 step is four rate evaluations plus the tableau's arithmetic, which grows
    by the same amount per state row whatever the model (the two-bar column's is
    counted from the tableau itself in test_bench)."""
    rows = {2: get_model("ziegler", "cubic"), 3: get_model("chain", "cubic", 3), 4: get_model("chain", "exact", 4)}
    overhead = {n: _tableau_overhead(model) for n, model in rows.items()}
    assert overhead[4] - overhead[3] == overhead[3] - overhead[2] > 0


def test_transcendental_calls_are_counted():
    assert rate_breakdown(get_model("chain", "exact", 4))["transcendental"] == 8  # sin, cos of each link
    assert rate_breakdown(get_model("chain", "cubic", 4))["transcendental"] == 0
    assert rate_breakdown(get_model("ziegler", "exact"))["transcendental"] == 4  # sin q1, sin q2, sin u, cos u


def _ldl_operations(n: int) -> int:
    """LDL^T without pivoting, counted from the algorithm: per pivot k a reciprocal and
    its relative floor (floor x diagonal; the rest-pivot floor is a per-run constant,
    compared, not computed); per row i > k the multiplier and a multiply-add per entry
    j >= i and for the right-hand side; back substitution: a multiply-add per entry
    above the diagonal and a scaling per row (n^3/3 + O(n^2) in all)."""
    elimination = sum(1 + 2 * (n - i) + 2 for k in range(n) for i in range(k + 1, n))
    back = sum(2 * (n - 1 - i) + 1 for i in range(n))
    return 2 * n + elimination + back


def test_solve_count_is_the_algorithms_unrolled_and_looped(monkeypatch):
    unrolled = {n: _solve_ops(n) for n in (3, 6)}
    monkeypatch.setattr(numba_codegen, "LDL_UNROLL_MAX", 2)
    for n, ops in unrolled.items():
        assert _solve_ops(n) == ops == _ldl_operations(n)
