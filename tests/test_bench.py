"""The benchmark runs and reports every figure with a unit (no test asserts a time)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pipeline.bench import format_report, plain_numpy_rk4, run_benchmarks
from pipeline.bench_flops import CountingFloat, count_executed, count_static, step_source
from pipeline.bench_peak import fma_peak, isa
from pipeline.bench_reference import bare_kernel_module, bare_kernel_source, bare_rk4
from pipeline.engines.numpy_engine import Schedule, integrate
from pipeline.engines.tableau import RK4
from pipeline.models import get_model


def test_baseline_is_the_same_rk4():
    """The baseline must compute what the engines compute, only slower."""
    model = get_model("ziegler", "cubic")
    params = model.batch(lam=np.linspace(0.5, 5.0, 8), mu=0.5, kappa=1.5, beta=0.5)  # gamma = 0: see the baseline
    y0 = model.initial_state(8, q1_0=0.3, q2_0=-0.2)
    ours = integrate(model, params, y0, Schedule.from_step(2.0, 0.01)).y
    np.testing.assert_allclose(plain_numpy_rk4(params, y0, 0.01, 200), ours, rtol=1e-11, atol=1e-14)


@pytest.mark.slow  # compiles two kernels when the cache is cold (about 15 s)
def test_bare_kernel_integrates_the_generated_equations():
    """The in-run reference is the engines' RK4 of the same generated equations,
    without observers: it agrees with the numpy engine (fastmath: to rounding, and
    strict IEEE), and its source carries the model's lane code and no observer."""
    model = get_model("ziegler", "cubic")
    params = model.batch(lam=np.linspace(0.5, 3.0, 70), mu=0.5, kappa=1.5, beta=0.5)  # 70: a partial block
    y0 = model.initial_state(70, q1_0=0.3, q2_0=-0.2)
    reference = integrate(model, params, y0, Schedule.from_step(2.0, 0.01)).y
    for fastmath in (True, False):
        ours = bare_rk4(bare_kernel_module(model, fastmath), model, params, y0, 0.01, 200)
        np.testing.assert_allclose(ours, reference, rtol=1e-9, atol=1e-14)
    source = bare_kernel_source(model)
    assert model.numba_source()[0] in source
    assert "hermite_peak" not in source and "radius" not in source


def _tableau_work(dim: int) -> int:
    """Operations of RK4's own arithmetic for a state of ``dim`` rows, from the
    tableau: a_ij h (not for a = 1), y + sum a_ij h k_j per stage row, then the
    grouped final weights (b h, the sums within each group, the products, the sum
    of the groups and + y)."""
    work = 0
    for row in RK4.a[1:]:
        terms = [a for a in row if a]
        work += sum(1 for a in terms if a != 1.0) + dim * 2 * len(terms)
    groups: dict[float, int] = {}
    for b in RK4.b:
        groups[b] = groups.get(b, 0) + 1
    work += len(groups) + dim * (sum(m - 1 for m in groups.values()) + len(groups) + (len(groups) - 1) + 1)
    return work


def _rate_operations(model) -> int:
    """Operations of one evaluation of the generated rate alone (executed)."""
    import types

    from pipeline.bench_flops import _counting_math, counting_numpy, layout_of

    namespace = {"numba": types.SimpleNamespace(njit=lambda *a, **k: lambda f: f), "np": counting_numpy(),
                 "math": _counting_math()}  # fmt: skip
    exec(step_source(model).replace("import math\n", "", 1), namespace)
    layout = layout_of(model)
    w = np.empty((layout.fields, 1), dtype=object)
    for row in range(layout.fields):
        w[row, 0] = CountingFloat(0.01 * (row + 1))
    CountingFloat.ops = 0
    namespace["rate"](w, 0, 0, layout.accel[0], layout.rows["KON"], None)
    return CountingFloat.ops


@pytest.mark.parametrize("key", [("ziegler", "cubic"), ("ziegler", "exact"), ("chain", "cubic", 3)])
def test_step_operations_read_from_the_source_equal_those_executed(key):
    """The static count (ast of the generated step) equals the operations actually
    performed (CountingFloat), and for N = 2 it is 4 rate evaluations plus the
    tableau's own arithmetic, counted independently from the tableau."""
    model = get_model(*key)
    assert count_static(model) == count_executed(model)
    if model.n_dof == 2:
        assert count_static(model) == RK4.stages * _rate_operations(model) + _tableau_work(4)


def test_isa_from_cpuinfo():
    text = "processor : 0\ncpu MHz : 2600.000\nflags : fpu sse2 avx2 fma {}\n"
    assert isa(text.format("avx512f avx512dq")) == {"isa": "AVX-512", "lanes": 8, "mhz": 2600.0, "nominal_gflops": 83.2}
    assert isa(text.format(""))["lanes"] == 4 and isa("flags : sse2\n")["lanes"] == 1


def test_fma_peak_measures_a_rate():
    assert math.isfinite(peak := fma_peak(lanes=4, rounds=1, reps=1000)) and peak > 0


@pytest.mark.slow
def test_quick_benchmark_reports_every_figure():
    report = run_benchmarks(quick=True)
    json.dumps(report)  # machine-readable as it stands
    figures = report["figures"]
    for name in (
        "baseline_numpy_plain_traj_steps_per_s",
        "engine_numpy_traj_steps_per_s",
        "solve_ivp_RK45_traj_steps_per_s",
        "solve_ivp_DOP853_traj_steps_per_s",
        "study_points_per_second_n_jobs_1",
        "study_points_per_second_n_jobs_2",
        "study_seconds_threads_2",
        "study_two_process_ceiling",
        "machine_two_process_ceiling",
        "memory_peak_mib",
        "refine_label_agreement",
        "refine_fraction_run",
        "bare_numba_fastmath_traj_steps_per_s",
        "bare_numba_strict_traj_steps_per_s",
        "peak_gflops_per_core_measured",
        "engine_numba_peak_fraction",
        "choice_as_is_traj_steps_per_s",
        "choice_all_observers_in_simd_loop_vs_as_is",
        "isa_avx2_only_engine_traj_steps_per_s",
        "startup_first_total_s",
        "startup_second_total_s",
    ):
        assert math.isfinite(figures[name]) and figures[name] > 0, name
    assert 0 < figures["refine_fraction_run"] <= 1 and 0 < figures["refine_label_agreement"] <= 1
    # A fitted exponent from two timed chain sizes: reported, but its sign is a timing
    # (the quick workload on a loaded machine measured -0.44), so only finiteness is checked.
    assert math.isfinite(figures["chain_step_cost_exponent"])
    # The printer's choices (numba engine): the O(N) cubic solve switched on at N = 3.
    assert figures["chain3_quadratic_solve_vs_shipped"] > 0
    assert figures["chain3_quadratic_solve_vs_shipped_paired"] > 0
    assert figures["flops_per_step"] == count_static(get_model("ziegler", "cubic"))
    assert "engine_numpy_vs_baseline" in report["ratios"] and "engine_numba_vs_bare_numba_fastmath" in report["ratios"]
    assert report["units"] and report["machine"]["cpu_count"] >= 1
    assert "baseline_numpy_plain" in format_report(report)


def test_bench_command_writes_the_report_it_prints(tmp_path, monkeypatch, capsys):
    import pipeline.bench
    from pipeline.cli import main

    report = {"date": "2026-12-13", "machine": {"cpu_count": 2, "platform": "x"}, "quick": True}
    report |= {"figures": {"engine_numba_traj_steps_per_s": 1.0e8}, "ratios": {"engine_numba_vs_baseline": 20.0}}
    monkeypatch.setattr(pipeline.bench, "run_benchmarks", lambda quick: report)
    out = tmp_path / "benchmarks" / "today.json"
    assert main(["bench", "--quick", "--json", "--out", str(out)]) == 0
    assert json.loads(capsys.readouterr().out) == report == json.loads(out.read_text())
    assert [p.name for p in out.parent.iterdir()] == ["today.json"]  # no temporary left
