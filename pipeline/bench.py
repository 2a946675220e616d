"""Benchmarks (``python -m pipeline bench``): throughput measured, never assumed.

Every figure is taken in one process and one run, so that the ratios to the plain
numpy baseline hold on a shared, noisy machine even when the absolute numbers move.
Per-core figures are taken with the process pinned to one core.

1. kernel: trajectory-steps per second of each engine on the standard workload
   (4096 trajectories, ziegler cubic model, lam = linspace(0.5, 3, 4096), mu = 0.5,
   c = 1, q0 = (0.01, 0.01), dt = 0.01, 20000 steps: nothing escapes, nothing is
   dropped), beside a plain numpy RK4 of model.md's two-bar equations written the
   obvious way (a fresh array for every operation: the baseline), beside the bare
   fused RK4 kernel of the same generated equations without observers, with and
   without fastmath (``pipeline.bench_reference``: the in-run reference of the
   numba engine) and beside scipy's solve_ivp (RK45 and DOP853) looping over a
   subset of the trajectories; the operations of a step (``pipeline.bench_flops``)
   over the measured FMA peak of a core (``pipeline.bench_peak``): the fraction of
   the machine's peak; the generator's choices (``kernel_choices``: the engine's
   kernel with one setting changed, in one process) and the instruction set
   (``isa_choices``: AVX-512 vs AVX2 code, in alternating subprocesses); start-up
   (``startup``: derivation and compilation in a fresh cache, then the second run);
   then the chain's throughput against its number of links (``chain_throughput``)
   and the fitted exponent of its step cost;
2. scaling: the default study at 384 x 384 (limit cycles certified: more than a
   minute on one worker) at n_jobs 1 and 2, beside the machine's and the study's
   two-process ceilings;
3. memory: peak resident memory of a 10^6-point sweep (short runs: the memory of a
   sweep does not grow with the number of steps);
4. the default study end to end, grid points classified per second, and at
   256 x 256 full and adaptively refined (label agreement, share of runs).
"""

from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Callable
from contextlib import contextmanager
from datetime import date
from functools import partial
from pathlib import Path

import numpy as np

from pipeline.engines.registry import get_engine, resolve_engine
from pipeline.engines.request import ObservationRequest
from pipeline.engines.schedule import Schedule
from pipeline.models import Model, Parameters, get_model

#: The standard workload of the kernel benchmark, and its --quick variant.
WORKLOAD = {"trajectories": 4096, "steps": 20000, "dt": 0.01, "mu": 0.5, "lam": (0.5, 3.0)}
QUICK = {"trajectories": 1024, "steps": 500}
#: solve_ivp runs this many trajectories of the workload (it loops in Python).
SOLVE_IVP_SUBSET = {"full": 16, "quick": 2}
#: Simulated seconds and repeats of the parallel-ceiling task (about 0.3 s a run).
CEILING_T_END = 100.0
CEILING_REPEATS = 4
#: Seed of the interleaved rounds' run orders (``_interleaved``).
ROUND_ORDER_SEED = 16
#: Interleaved rounds of the kernel benchmark (each method keeps its best round).
KERNEL_ROUNDS = {"full": 5, "quick": 1}
#: Rounds of the scaling runs (best of each way; the ceilings: best of the rounds).
SCALING_ROUNDS = {"full": 2, "quick": 1}
#: (lam points, mu points) of the scaling runs: the issue asks for the two-worker
#: speed-up on a study of at least a minute: the default study at 384 x 384
#: (147,456 points, about 55 % of them limit cycles shot and certified; at 256 x 256
#: one worker took 59 s at load 3.6).
SCALING_GRID = {"full": (384, 384), "quick": (33, 17)}
#: Grid points and steps of the memory benchmark's sweep.
MEMORY_SWEEP = {"full": (1000, 1000), "quick": (100, 100)}
MEMORY_T_END = {"full": 10.0, "quick": 10.0}
DEFAULT_STUDY = Path("configs/lambda_mu.yaml")
#: Links of the chain throughput runs, per variant (the exact one beside the cubic:
#: a fresh cache derives and compiles N = 40 in about 2 + 2 minutes per variant),
#: and (trajectories, floating-point operations per run, interleaved rounds, fewest
#: steps): the steps of a run are the operations over the trajectories x the step's
#: count (``bench_flops``), about a second a run at 2-3 GFLOP/s.
CHAIN_LINKS = {"full": {"cubic": (2, 3, 5, 10, 20, 40), "exact": (2, 3, 5, 10, 20, 40)}, "quick": {"cubic": (2, 3)}}
CHAIN_WORK = {"full": (1024, 3e9, 2, 10), "quick": (64, 2e7, 1, 10)}
#: The printer's structure choices timed beside the chain runs (numba engine only):
#: (variant, links) -> (name, changes to pipeline.models.codegen's switches), each
#: against the same chain as shipped, in the same interleaved rounds: sin and cos by
#: libm's scalar calls instead of ``lane_trig`` (the exact chains), and the cubic
#: chain's dense LDL^T instead of its O(N) solve. (quick: the O(N) solve switched on
#: at N = 3, below its crossover, so that the path runs.)
CHAIN_CHOICES = {
    "full": {
        ("exact", 2): ("libm_trig", {"LANE_TRIG": False}),
        ("exact", 5): ("libm_trig", {"LANE_TRIG": False}),
        ("exact", 10): ("libm_trig", {"LANE_TRIG": False}),
        ("cubic", 10): ("dense_solve", {"QUADRATIC_SOLVE_MIN": None}),
        ("cubic", 20): ("dense_solve", {"QUADRATIC_SOLVE_MIN": None}),
    },
    "quick": {("cubic", 3): ("quadratic_solve", {"QUADRATIC_SOLVE_MIN": 3})},
}
#: (lam points, mu points, refinement levels) of the scaling and refinement runs.
REFINE_GRID = {"full": (256, 256, 4), "quick": (33, 17, 2)}


@contextmanager
def pinned_to_one_core():
    """Run the block on a single core (per-core figures); restores the affinity. The
    core is chosen by process id, so that two benchmarks run at once on a shared
    machine do not both land on its first core."""
    if not hasattr(os, "sched_setaffinity"):
        yield
        return
    previous = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {sorted(previous)[os.getpid() % len(previous)]})
    try:
        yield
    finally:
        os.sched_setaffinity(0, previous)


#: The model of the standard workload.
STANDARD_MODEL = ("ziegler", "cubic")


def _standard_model() -> Model:
    return get_model(*STANDARD_MODEL)


def _workload(quick: bool) -> tuple[Parameters, np.ndarray, int]:
    n = QUICK["trajectories"] if quick else WORKLOAD["trajectories"]
    steps = QUICK["steps"] if quick else WORKLOAD["steps"]
    model = _standard_model()
    params = model.batch(lam=np.linspace(*WORKLOAD["lam"], n), mu=WORKLOAD["mu"], c=1.0)
    return params, model.initial_state(n), steps


def model_md_cubic_derivative(params: Parameters, y: np.ndarray) -> np.ndarray:
    """dy/dt of the paper's cubic two-bar model (eq. 13) exactly as model.md prints it
    (gravity g(q) = q), the obvious numpy way: the baseline's right-hand side,
    independent of the generated code (the tests hold the two equal at gamma = 0,
    the workload's case) and written as the previous hand-written model was, so that
    the ratios stay comparable across versions."""
    q1, q2, v1, v2 = y
    lam, mu, c, kappa, beta, gamma = params.lam, params.mu, params.c, params.kappa, params.beta, params.gamma
    d = q1 - q2
    m12 = 1.0 - 0.5 * d * d
    r1 = (lam * c * (d - d * d * d / 6.0) - d * v2 * v2 - mu * (v1 + beta * (v1 - v2))
          - c * (q1 + kappa * d) + 3.0 * gamma * q1)  # fmt: skip
    r2 = d * v1 * v1 + mu * beta * (v1 - v2) + c * kappa * d + gamma * q2
    det = 3.0 - m12 * m12
    return np.stack([v1, v2, (r1 - m12 * r2) / det, (3.0 * r2 - m12 * r1) / det])


def plain_numpy_rk4(params: Parameters, y: np.ndarray, dt: float, steps: int) -> np.ndarray:
    """The baseline: RK4 the obvious way, a fresh array for every operation."""
    for _ in range(steps):
        k1 = model_md_cubic_derivative(params, y)
        k2 = model_md_cubic_derivative(params, y + 0.5 * dt * k1)
        k3 = model_md_cubic_derivative(params, y + 0.5 * dt * k2)
        k4 = model_md_cubic_derivative(params, y + dt * k3)
        y = y + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return y


def _timed(run: Callable[[], object]) -> float:
    start = time.perf_counter()
    run()
    return time.perf_counter() - start


def _interleaved(
    runs: dict[str, tuple[int, Callable[[], object]]], rounds: int, round_rates: dict[str, list[float]] | None = None
) -> tuple[dict, dict]:
    """Work / best time of each run over ``rounds`` interleaved rounds, pinned to one
    core, and each run's spread (1 - best / worst time: how noisy the machine was).
    The order of the runs is shuffled in every round (seeded: the same orders every
    time), so that no run always follows the same other: with a rotated order (which
    keeps neighbours) the engine's kernel, always timed right after the numpy engine,
    measured 0.35-0.38x the bare kernel in every round, against 0.82x in a process
    timing only those two (2026-12-15; the numpy run's memory traffic or its BLAS
    threads are the suspects);
    ``round_rates``, when given, receives every round's rate (work / seconds) of each
    run (for ``paired_ratio``)."""
    names = list(runs)
    times: dict[str, list[float]] = {name: [] for name in names}
    orders = np.random.default_rng(ROUND_ORDER_SEED)
    with pinned_to_one_core():
        for _ in range(rounds):
            for index in orders.permutation(len(names)):
                times[names[index]].append(_timed(runs[names[index]][1]))
    if round_rates is not None:
        round_rates.update({name: [work / t for t in times[name]] for name, (work, _) in runs.items()})
    best = {name: min(times[name]) for name in names}
    rates = {name: work / best[name] for name, (work, _) in runs.items()}
    return rates, {name: 1.0 - best[name] / max(times[name]) for name in names}


def paired_ratio(round_rates: dict[str, list[float]], faster: str, reference: str) -> float:
    """Median over the rounds of the rate of ``faster`` over that of ``reference``
    in the same round: the two ran next to each other, under the same load; beside
    the ratio of the bests, which may come from different rounds."""
    per_round = [mine / theirs for mine, theirs in zip(round_rates[faster], round_rates[reference], strict=True)]
    return float(np.median(per_round))


def kernel_throughput(
    quick: bool = False, round_rates: dict[str, list[float]] | None = None
) -> tuple[dict[str, float], dict[str, float]]:
    """Trajectory-steps per second per core of each engine, the baseline, the bare
    fused RK4 reference (with and without fastmath) and solve_ivp; and the spread of
    each (see ``_interleaved``).

    The runs are interleaved over ``KERNEL_ROUNDS`` rounds and each keeps its best
    round (as timeit does): on a shared machine a slow round is someone else's load,
    and interleaving exposes every method to the same conditions.
    """
    from scipy.integrate import solve_ivp

    params, y0, steps = _workload(quick)
    model = _standard_model()
    n = len(params)
    dt = WORKLOAD["dt"]
    schedule = Schedule.from_step(steps * dt, dt).for_batch(n)
    request = ObservationRequest(256, 0.1, 0.5, 2.5)
    subset = SOLVE_IVP_SUBSET["quick" if quick else "full"]

    def solve_ivp_loop(method: str) -> None:
        for i in range(subset):
            one = params.take([i])
            solve_ivp(
                lambda _t, y, one=one: model.derivative(one, y.reshape(4, 1)).ravel(),
                (0.0, steps * dt),
                y0[:, i],
                method=method,
            )

    runs: dict[str, tuple[int, Callable[[], object]]] = {
        "baseline_numpy_plain": (n * steps, lambda: plain_numpy_rk4(params, y0, dt, steps)),
        "engine_numpy": (n * steps, lambda: get_engine("numpy")(model, params, y0, schedule, request)),
    }
    if resolve_engine("auto") == "numba":
        from pipeline.engines.numba_engine import warm_up

        warm_up((model,))
        runs["engine_numba"] = (n * steps, lambda: get_engine("numba")(model, params, y0, schedule, request))
        runs.update(_bare_runs(model, params, y0, dt, steps))
    for method in ("RK45", "DOP853"):
        runs[f"solve_ivp_{method}"] = (subset * steps, lambda method=method: solve_ivp_loop(method))
    return _interleaved(runs, KERNEL_ROUNDS["quick" if quick else "full"], round_rates)


def _bare_runs(model: Model, params: Parameters, y0: np.ndarray, dt: float, steps: int) -> dict:
    """The bare fused RK4 kernels of ``model`` (with and without fastmath), loaded or
    compiled before they are timed."""
    from pipeline.bench_reference import bare_kernel_module, bare_rk4

    runs = {}
    for name, fastmath in (("bare_numba_fastmath", True), ("bare_numba_strict", False)):
        module = bare_kernel_module(model, fastmath)
        bare_rk4(module, model, params, y0, dt, 2)
        runs[name] = (y0.shape[1] * steps, partial(bare_rk4, module, model, params, y0, dt, steps))
    return runs


#: The generator's settings compared by ``kernel_choices`` (name: changes to
#: pipeline.engines.numba_codegen), each against the engine's kernel as it is.
KERNEL_CHOICES = {
    "all_observers_in_simd_loop": {"DEFER_RARE": False},
    "rare_marks_in_a_row": {"RARE_BITS": False},
    "no_fastmath": {"FASTMATH": frozenset()},
    "contract_only": {"FASTMATH": frozenset({"contract"})},
    "block_128": {"block_size": lambda n_dof: 128},
    "block_32": {"block_size": lambda n_dof: 32},
}
#: Trajectories x steps and interleaved rounds of the choices (shorter runs, more
#: rounds: the best of many short rounds is the least disturbed by other users).
CHOICE_WORK = {"full": (4096, 4000, 9), "quick": (256, 200, 1)}


@contextmanager
def _module_settings(module_name: str, changes: dict[str, object]):
    """The module ``module_name`` with some settings changed, restored afterwards:
    pipeline.models.codegen's switches (they enter the models' digest, so each variant's
    code is cached apart) or pipeline.engines.numba_codegen's (the kernels' cache names
    follow them, so each variant is its own cached kernel)."""
    import importlib

    module = importlib.import_module(module_name)
    saved = {name: getattr(module, name) for name in changes}
    for name, value in changes.items():
        setattr(module, name, value)
    try:
        yield
    finally:
        for name, value in saved.items():
            setattr(module, name, value)


def _printer_settings(changes: dict[str, object]):
    return _module_settings("pipeline.models.codegen", changes)


def _generator_settings(changes: dict[str, object]):
    return _module_settings("pipeline.engines.numba_codegen", changes)


def kernel_choices(quick: bool = False) -> dict[str, float]:
    """What each choice of the kernel generator is worth: the engine's kernel as it
    is, the same kernel with one setting of ``KERNEL_CHOICES`` changed, and the bare
    fused fastmath reference, interleaved in one process (pinned, best of the rounds);
    figures are throughputs and ratios to the engine's kernel as it is."""
    from pipeline.engines.numba_engine import kernel_module, run_kernel

    if resolve_engine("auto") != "numba":
        return {}
    n, steps, rounds = CHOICE_WORK["quick" if quick else "full"]
    model = _standard_model()
    params = model.batch(lam=np.linspace(*WORKLOAD["lam"], n), mu=WORKLOAD["mu"], c=1.0)
    y0 = model.initial_state(n)
    dt = WORKLOAD["dt"]
    schedule = Schedule.from_step(steps * dt, dt).for_batch(n)
    request = ObservationRequest(256, 0.1, 0.5, 2.5)
    modules = {"as_is": kernel_module(model)}
    for name, changes in KERNEL_CHOICES.items():
        with _generator_settings(changes):
            modules[name] = kernel_module(model)
    runs = {}
    for name, module in modules.items():
        run_kernel(module, model, params, y0, Schedule.from_step(2 * dt, dt), request)  # compile or load
        runs[name] = (n * steps, partial(run_kernel, module, model, params, y0, schedule, request))
    runs["bare_fastmath"] = _bare_runs(model, params, y0, dt, steps)["bare_numba_fastmath"]
    rates, spreads = _interleaved(runs, rounds)
    figures = {f"choice_{name}_traj_steps_per_s": rate for name, rate in rates.items()}
    figures.update({f"choice_{name}_vs_as_is": rate / rates["as_is"] for name, rate in rates.items()})
    figures["choice_largest_spread"] = max(spreads.values())
    return figures


#: The instruction-set choices of ``isa_choices``: environment of the subprocess.
#: "default" is the engine's own (x86-64-v3 scheduling, every host feature allowed).
def _isa_environments() -> dict[str, dict[str, str]]:
    from llvmlite import binding

    host_name = binding.get_host_cpu_name()
    features = binding.get_host_cpu_features().flatten()
    avx2 = ",".join(f"-{f[1:]}" if f[1:].startswith("avx512") else f for f in features.split(","))
    return {
        "default": {},
        f"host_{host_name}": {"NUMBA_CPU_NAME": host_name},
        "avx2_only": {"NUMBA_CPU_NAME": "x86-64-v3", "NUMBA_CPU_FEATURES": avx2},
    }


_ISA_SCRIPT = """
import json, os, sys, numpy as np
from pipeline.bench import CHOICE_WORK, WORKLOAD, _bare_runs, _interleaved, _standard_model
from pipeline.engines.numba_engine import kernel_module, run_kernel
from pipeline.engines.request import ObservationRequest
from pipeline.engines.schedule import Schedule
from functools import partial
n, steps, rounds = CHOICE_WORK[sys.argv[1]]
model = _standard_model()
params = model.batch(lam=np.linspace(*WORKLOAD["lam"], n), mu=WORKLOAD["mu"], c=1.0)
y0 = model.initial_state(n)
dt = WORKLOAD["dt"]
request = ObservationRequest(256, 0.1, 0.5, 2.5)
module = kernel_module(model)
run_kernel(module, model, params, y0, Schedule.from_step(2 * dt, dt), request)
runs = {"engine": (n * steps, partial(run_kernel, module, model, params, y0,
                                      Schedule.from_step(steps * dt, dt).for_batch(n), request))}
runs["bare"] = _bare_runs(model, params, y0, dt, steps)["bare_numba_fastmath"]
print(json.dumps(_interleaved(runs, max(1, rounds // 3))[0]))
"""


def isa_choices(quick: bool = False) -> dict[str, float]:
    """The engine's kernel and the bare reference compiled for other instruction sets
    (numba's CPU name and features are process-wide: one subprocess per choice, the
    choices alternating over three rounds, each keeping its best). Figures: the
    throughputs and each choice's ratio to the default."""
    if resolve_engine("auto") != "numba":
        return {}
    key = "quick" if quick else "full"
    environments = _isa_environments()
    best: dict[str, dict[str, float]] = {name: {} for name in environments}
    for _ in range(1 if quick else 3):
        for name, extra in environments.items():
            env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES")}
            result = subprocess.run(
                [sys.executable, "-c", _ISA_SCRIPT, key], capture_output=True, text=True, check=True, env=env | extra
            )
            for kernel, rate in json.loads(result.stdout.strip().splitlines()[-1]).items():
                best[name][kernel] = max(best[name].get(kernel, 0.0), rate)
    figures = {}
    for name, rates in best.items():
        for kernel, rate in rates.items():
            figures[f"isa_{name}_{kernel}_traj_steps_per_s"] = rate
            figures[f"isa_{name}_{kernel}_vs_default"] = rate / best["default"][kernel]
    return figures


def peak_fraction(kernel: dict[str, float]) -> tuple[dict[str, float], dict[str, object]]:
    """The operations of one generated RK4 step of the standard model (counted from
    its source, ``bench_flops``), the measured FMA peak of one core (``bench_peak``),
    and the GFLOP/s and fraction of that peak of each numba kernel in ``kernel``
    (trajectory-steps per second). Returns the figures and the ISA description."""
    from pipeline.bench_flops import count_static
    from pipeline.bench_peak import fma_peak, isa

    flops = count_static(_standard_model())
    with pinned_to_one_core():
        peak = max(fma_peak() for _ in range(3))
    description = isa()
    figures = {
        "flops_per_step": float(flops),
        "peak_gflops_per_core_measured": peak,
        "peak_gflops_per_core_nominal": float(description["nominal_gflops"]),
    }
    for name in ("engine_numba", "bare_numba_fastmath", "bare_numba_strict"):
        if name in kernel:
            figures[f"{name}_gflops"] = kernel[name] * flops / 1e9
            figures[f"{name}_peak_fraction"] = kernel[name] * flops / 1e9 / peak
    return figures, description


_STARTUP_SCRIPT = """
import json, sys, time
start = time.perf_counter()
import numpy as np
from pipeline.engines.numba_engine import numba_engine
from pipeline.engines.request import ObservationRequest
from pipeline.engines.schedule import Schedule
from pipeline.models import get_model
imported = time.perf_counter()
model = get_model(*sys.argv[1:])
model.numba_source()
derived = time.perf_counter()
numba_engine(model, model.batch(n=2), model.initial_state(2), Schedule.from_step(0.1, 0.01).for_batch(2),
             ObservationRequest(4, 0.1, 0.5, 2.5))
ran = time.perf_counter()
print(json.dumps({"import": imported - start, "derive": derived - imported, "kernel": ran - derived,
                  "total": ran - start}))
"""


#: The study of the start-up's whole-command runs: the default study on a grid so
#: small (3 x 3, a few of its limit cycles certified) that the command is start-up.
STARTUP_SWEEP = ("--set", "grid.lam.num=3", "--set", "grid.mu.num=3", "--quiet", "--force")


def startup(quick: bool = False) -> dict[str, float]:
    """Seconds from a fresh process to a first kernel result (import, derivation and
    printing of the model's code, generation and compilation or loading of its
    kernel), in a fresh cache directory (PIPELINE_CACHE_DIR and NUMBA_CACHE_DIR both
    empty: what a new machine pays) and then again with that cache (every later run);
    and the same for the whole command ``pipeline sweep`` of the default study on a
    3 x 3 grid (STARTUP_SWEEP), which also compiles the shooting's flow kernel
    (``pipeline.study.kernels``); and the two kernels' compilation one after the
    other against side by side (``_compile_layouts``)."""
    if resolve_engine("auto") != "numba":
        return {}
    figures: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        env = os.environ | {"PIPELINE_CACHE_DIR": f"{tmp}/pipeline", "NUMBA_CACHE_DIR": f"{tmp}/numba"}
        for run in ("first", "second"):
            result = subprocess.run(
                [sys.executable, "-c", _STARTUP_SCRIPT, *STANDARD_MODEL], capture_output=True, text=True,
                check=True, env=env,
            )  # fmt: skip
            for phase, seconds in json.loads(result.stdout.strip().splitlines()[-1]).items():
                figures[f"startup_{run}_{phase}_s"] = seconds
    with tempfile.TemporaryDirectory() as tmp:
        env = os.environ | {"PIPELINE_CACHE_DIR": f"{tmp}/pipeline", "NUMBA_CACHE_DIR": f"{tmp}/numba"}
        command = [sys.executable, "-m", "pipeline", "sweep", str(DEFAULT_STUDY), "--out", f"{tmp}/startup.parquet"]
        for run in ("first", "second"):
            started = time.perf_counter()
            subprocess.run([*command, *STARTUP_SWEEP], capture_output=True, text=True, check=True, env=env)
            figures[f"startup_{run}_sweep_command_s"] = time.perf_counter() - started
    figures.update(_compile_layouts())
    return figures


#: Fresh-cache compilations of the default study's two kernels per layout (best of).
COMPILE_LAYOUT_ROUNDS = 2
_COMPILE_SCRIPT = """
import sys, time
from pipeline.study import kernels
from pipeline.study.config import load_config
config = load_config(sys.argv[1])
kernels.PARALLEL_COMPILE = sys.argv[2] == "side_by_side"
start = time.perf_counter()
kernels.compile_side_by_side(config, kernels.needed_kernels(config))
print(time.perf_counter() - start)
"""


def _compile_layouts() -> dict[str, float]:
    """Seconds to compile the default study's integrator and shooting flow in a fresh
    cache: one after the other in one process, or the flow in a child process at the
    same time (``pipeline.study.kernels.PARALLEL_COMPILE``), in alternate rounds."""
    best = {"side_by_side": np.inf, "one_by_one": np.inf}
    for _ in range(COMPILE_LAYOUT_ROUNDS):
        for layout in best:
            with tempfile.TemporaryDirectory() as tmp:
                env = os.environ | {"PIPELINE_CACHE_DIR": f"{tmp}/pipeline", "NUMBA_CACHE_DIR": f"{tmp}/numba"}
                result = subprocess.run(
                    [sys.executable, "-c", _COMPILE_SCRIPT, str(DEFAULT_STUDY), layout], capture_output=True,
                    text=True, check=True, env=env,
                )  # fmt: skip
                best[layout] = min(best[layout], float(result.stdout.split()[-1]))
    return {f"startup_compile_{layout}_s": seconds for layout, seconds in best.items()}


def _sweep_seconds(
    config_path: Path, n_jobs: int, out_dir: Path, quick: bool, backend: str, half: int | None = None
) -> tuple[float, int]:
    """Seconds and points of the default study at SCALING_GRID resolution (``half``
    0 or 1: only its even or odd mu rows, two halves of nearly equal work: the lower
    and upper halves by mu are not, their damping decides how soon runs stop)."""
    seconds, outcome, _ = _sweep_run(config_path, n_jobs, out_dir, quick, backend, half)
    return seconds, outcome.points


def _sweep_run(
    config_path: Path, n_jobs: int, out_dir: Path, quick: bool, backend: str, half: int | None = None
) -> tuple[float, object, float]:
    """``_sweep_seconds``'s run: its seconds, its SweepOutcome (with the chunks'
    timings) and the CPU seconds of this process meanwhile (the parent's, beside
    worker processes; the workers' too with threads or in-process)."""
    from pipeline.study.config import load_config
    from pipeline.study.kernels import load_kernels, needed_kernels
    from pipeline.study.sweep import run_sweep

    lam_num, mu_num = SCALING_GRID["quick" if quick else "full"]
    mu = np.linspace(0.0, 2.5, mu_num)
    if half is not None:
        mu = mu[half::2]
    # At its own 91 x 51 the default study takes about a second with numba: too short
    # to measure workers rather than their start-up.
    overrides: dict[str, object] = {
        "run.n_jobs": n_jobs,
        "run.backend": backend,
        "output": str(out_dir / f"bench-{n_jobs}-{backend}-{half}.parquet"),
        "grid.lam": {"start": 0.5, "stop": 5.0, "num": lam_num},
        "grid.mu": {"values": mu.tolist()},
    }
    if quick:
        overrides["solver.t_end"] = 100
    config = load_config(config_path, overrides)
    # A worker process loads the kernels (the integrator, and the shooting flow when
    # the study certifies) before it is timed.
    load_kernels(config, needed_kernels(config))
    cpu = _own_cpu_seconds()
    start = time.perf_counter()
    outcome = run_sweep(config, progress=False, force=True)
    return time.perf_counter() - start, outcome, _own_cpu_seconds() - cpu


def _own_cpu_seconds() -> float:
    """User + system CPU seconds of this process (its threads; not its children)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def overhead_figures(name: str, outcome, parent_cpu: float, seconds: float) -> dict[str, float]:
    """Where the workers' time of one sweep went (``pipeline.study.timing``): the
    mean worker's share of the wall time before its first chunk, between chunks,
    after its last while another computes (and ``tail_s``, seconds), after the last
    chunk of all (the parent's serial end: the last rows written, the file committed
    and read back), computing, and of that descheduled (runnable, not running); and
    this process's CPU over the wall time (``parent_cpu_share``: the parent of worker
    processes competes with them for the cores)."""
    from pipeline.study.timing import PARTS, idle_breakdown

    breakdown = idle_breakdown(outcome.chunk_timings, *outcome.clock_span)
    figures = {f"{name}_{part}_share": breakdown.get(part, float("nan")) for part in (*PARTS, "descheduled")}
    figures[f"{name}_tail_s"] = breakdown.get("tail_s", float("nan"))
    figures[f"{name}_parent_cpu_share"] = parent_cpu / seconds
    return figures


def _kernel_task() -> float:
    """Best of CEILING_REPEATS runs (s) of a fixed kernel workload: the parallel
    ceiling's unit of work (4096 trajectories of the standard workload)."""
    params, y0, _ = _workload(quick=False)
    schedule = Schedule.from_step(CEILING_T_END, WORKLOAD["dt"]).for_batch(len(params))
    request = ObservationRequest(256, 0.1, 0.5, 2.5)
    engine = get_engine("auto")
    model = _standard_model()
    engine(model, params, y0, schedule, request)  # load the kernel first
    return min(_timed(lambda: engine(model, params, y0, schedule, request)) for _ in range(CEILING_REPEATS))


def parallel_ceiling() -> float:
    """What this machine gives two processes: the throughput of two copies of one
    kernel workload run at once in two workers, over one copy run alone. Two cores
    of a shared or virtual machine (hyperthreads, power limits) often give less than
    2x; the sweep's speed-up is to be read against this."""
    from joblib import Parallel, delayed

    alone = _kernel_task()
    together = Parallel(n_jobs=2, backend="loky")(delayed(_kernel_task)() for _ in range(2))
    return 2.0 * alone / max(together)


def _half_study_seconds(half: int, out_dir: str, quick: bool, warm: bool = False) -> float:
    """Seconds of one half of the study; ``warm``: after a quick run of it (a fresh
    worker's first sweep pays its imports and first calls, about a second, which the
    halves run one after the other in one process pay once)."""
    if warm:
        _sweep_seconds(DEFAULT_STUDY, 1, Path(out_dir), True, "sequential", half)
    return _sweep_seconds(DEFAULT_STUDY, 1, Path(out_dir), quick, "sequential", half)[0]


def study_ceiling(quick: bool = False) -> float:
    """The same for the study itself: its two halves (alternate mu rows) run one after the other
    in one process, over both at once in two independent processes (no chunks
    shared, nothing coordinated): the best any two-worker sweep could do here."""
    from joblib import Parallel, delayed

    with tempfile.TemporaryDirectory() as tmp:
        alone = sum(_half_study_seconds(half, tmp, quick, warm=True) for half in (0, 1))
        together = Parallel(n_jobs=2, backend="loky")(
            delayed(_half_study_seconds)(half, tmp, quick, warm=True) for half in (0, 1)
        )
    return alone / max(together)


def scaling(quick: bool = False) -> dict[str, float]:
    """The default study (at SCALING_GRID resolution) end to end with one worker and
    with two: loky worker processes started afresh (cold: what one command pays) and
    already running (warm: the scaling itself), and two threads (no start-up; the
    numba kernel releases the GIL), beside what two independent processes get out of
    this machine (``parallel_ceiling``, ``study_ceiling``); beside the speed-up, where
    the time of the best warm two-worker run and of the best one-worker run went
    (``overhead_figures``: ``study_n_jobs_2_*`` and ``study_n_jobs_1_*``)."""
    from joblib.externals.loky import get_reusable_executor

    get_reusable_executor().shutdown(wait=True)  # the cold run starts its workers
    rounds = SCALING_ROUNDS["quick" if quick else "full"]
    with tempfile.TemporaryDirectory() as tmp:
        cold, points = _sweep_seconds(DEFAULT_STUDY, 2, Path(tmp), quick, "loky")
        # Interleaved rounds, each way keeping its best (as the kernel benchmark).
        two = threads = one = np.inf
        for _ in range(rounds):
            seconds, outcome, cpu = _sweep_run(DEFAULT_STUDY, 2, Path(tmp), quick, "loky")
            if seconds < two:
                two, overheads_two = seconds, overhead_figures("study_n_jobs_2", outcome, cpu, seconds)
            threads = min(threads, _sweep_seconds(DEFAULT_STUDY, 2, Path(tmp), quick, "threads")[0])
            seconds, outcome, cpu = _sweep_run(DEFAULT_STUDY, 1, Path(tmp), quick, "sequential")
            if seconds < one:
                one, overheads_one = seconds, overhead_figures("study_n_jobs_1", outcome, cpu, seconds)
            del outcome  # its frame
    ceiling = max(study_ceiling(quick) for _ in range(rounds))
    return {
        **overheads_two,
        **overheads_one,
        "study_points": points,
        "study_points_per_second_n_jobs_1": points / one,
        "study_points_per_second_n_jobs_2": points / two,
        "study_seconds_n_jobs_1": one,
        "study_seconds_n_jobs_2": two,
        "study_seconds_n_jobs_2_cold": cold,
        "study_seconds_threads_2": threads,
        "study_speedup_2_workers": one / two,
        "study_speedup_2_workers_cold": one / cold,
        "study_speedup_2_threads": one / threads,
        "machine_two_process_ceiling": max(parallel_ceiling() for _ in range(rounds)),
        "study_two_process_ceiling": ceiling,
        "study_parallel_efficiency": one / two / ceiling,
    }


def peak_memory(quick: bool = False) -> dict[str, float]:
    """Peak resident memory (MiB) of a sweep of 10^6 points, in a fresh process; its
    runs are too short to decide (undetermined), so shooting for their cycles is off:
    it would shoot for every one of them (more than 15 minutes), not measure memory."""
    lam_num, mu_num = MEMORY_SWEEP["quick" if quick else "full"]
    t_end = MEMORY_T_END["quick" if quick else "full"]
    with tempfile.TemporaryDirectory() as tmp:
        script = textwrap.dedent(f"""
            import resource
            from pipeline.study.config import config_from_dict
            from pipeline.study.sweep import run_sweep
            config = config_from_dict({{
                "grid": {{"lam": {{"start": 0.5, "stop": 5.0, "num": {lam_num}}},
                          "mu": {{"start": 0.0, "stop": 2.5, "num": {mu_num}}}}},
                "solver": {{"t_end": {t_end}, "t_max": {t_end}, "dt": 0.1, "certify": False}},
                "run": {{"chunk_size": 4096, "n_jobs": 1, "backend": "sequential"}},
                "output": r"{tmp}/memory.parquet"}})
            run_sweep(config, progress=False)
            print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
        """)
        start = time.perf_counter()
        result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
        seconds = time.perf_counter() - start
    return {
        "memory_sweep_points": lam_num * mu_num,
        "memory_peak_mib": int(result.stdout.split()[-1]) / 1024,
        "memory_sweep_seconds": seconds,
    }


def refinement(quick: bool = False) -> dict[str, float]:
    """The default study at 256 x 256, full and refined: agreement of the labels,
    share of the grid that was run, and points per second of each."""
    from pipeline.study.config import load_config
    from pipeline.study.sweep import run_sweep

    lam_num, mu_num, levels = REFINE_GRID["quick" if quick else "full"]
    figures: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        frames = {}
        for name, refine in (("full", 0), ("refined", levels)):
            overrides = {
                "grid.lam": {"start": 0.5, "stop": 5.0, "num": lam_num},
                "grid.mu": {"start": 0.0, "stop": 2.5, "num": mu_num},
                "refine.levels": refine,
                "output": f"{tmp}/{name}.parquet",
            }
            if quick:
                overrides["solver.t_end"] = 100
            config = load_config(DEFAULT_STUDY, overrides)
            start = time.perf_counter()
            frames[name] = run_sweep(config, progress=False, force=True).frame
            figures[f"refine_{name}_points_per_second"] = len(frames[name]) / (time.perf_counter() - start)
    full, refined = frames["full"], frames["refined"]
    figures["refine_grid_points"] = len(full)
    figures["refine_levels"] = levels
    figures["refine_label_agreement"] = float((full["label"].to_numpy() == refined["label"].to_numpy()).mean())
    figures["refine_fraction_run"] = float((~refined["inferred"]).mean())
    return figures


def chain_throughput(quick: bool = False) -> dict[str, float]:
    """Trajectory-steps per second per core of the fastest engine on the chain of
    N links (CHAIN_LINKS, per variant), the lumped Beck column at lam = 0.2..0.8 of
    Beck's load 20.05 / N^2 (stable, nothing escapes); the operations of a step
    (``bench_flops.count_executed``: FMA = 2) and the GFLOP/s they make; the seconds of
    each model's first call (derivation and compilation in a fresh cache, loading in
    a warm one), made before anything is timed; and the exponent of the per-step cost
    in N, fitted over all N (log cost against log N) and between the two largest N
    (``_large``: the cost is no power law, the O(N^3) solve takes over at large N);
    and the printer's structure choices (CHAIN_CHOICES: ``<chain>_<choice>_vs_shipped``,
    the ratio of the bests, and ``_paired``, the median of the rounds' ratios). The
    runs are timed in interleaved rounds (``_interleaved``, pinned, best of each)."""
    from pipeline.bench_flops import count_executed

    key = "quick" if quick else "full"
    trajectories, budget, rounds, fewest = CHAIN_WORK[key]
    engine_name = resolve_engine("auto")
    engine = get_engine(engine_name)
    figures: dict[str, float] = {}
    runs: dict[str, tuple[int, Callable[[], object]]] = {}
    flops: dict[str, int] = {}
    for variant, links in CHAIN_LINKS[key].items():
        for n_links in links:
            name = f"chain{n_links}{'' if variant == 'cubic' else '_' + variant}"
            model = get_model("chain", variant, n_links)
            params = model.batch(n=trajectories, lam=np.linspace(0.2, 0.8, trajectories) * 20.05 / n_links**2, mu=0.5)
            y0 = model.initial_state(trajectories)
            dt = 0.2 / n_links  # resolves the fastest linear mode of the lumped column
            request = ObservationRequest(64, 0.1, 0.5, 10.0)
            start = time.perf_counter()
            engine(model, params, y0, Schedule.from_step(2 * dt, dt).for_batch(trajectories), request)
            figures[f"{name}_first_call_s"] = time.perf_counter() - start
            flops[name] = count_executed(model)
            steps = max(fewest, int(budget / (trajectories * flops[name])))
            schedule = Schedule.from_step(steps * dt, dt).for_batch(trajectories)
            runs[name] = (trajectories * steps, partial(engine, model, params, y0, schedule, request))
    choices = _chain_choices(key, trajectories, budget, fewest) if engine_name == "numba" else {}
    round_rates: dict[str, list[float]] = {}
    rates, _ = _interleaved({**runs, **{name: run for name, (_, run) in choices.items()}}, rounds, round_rates)
    for name, (shipped, _) in choices.items():
        figures[f"{name}_traj_steps_per_s"] = rates[name]
        figures[f"{name}_vs_shipped"] = rates[name] / rates[shipped]
        figures[f"{name}_vs_shipped_paired"] = paired_ratio(round_rates, name, shipped)
    for variant, links in CHAIN_LINKS[key].items():
        costs = []
        for n_links in links:
            name = f"chain{n_links}{'' if variant == 'cubic' else '_' + variant}"
            figures[f"{name}_{engine_name}_traj_steps_per_s"] = rates[name]
            figures[f"{name}_flops_per_step"] = flops[name]
            figures[f"{name}_{engine_name}_gflops"] = rates[name] * flops[name] / 1e9
            costs.append(1.0 / rates[name])
        if len(links) >= 2:
            label = "chain" if variant == "cubic" else f"chain_{variant}"
            logs = np.log(np.asarray(links, dtype=float)), np.log(costs)
            figures[f"{label}_step_cost_exponent"] = float(np.polyfit(*logs, 1)[0])
            figures[f"{label}_step_cost_exponent_large"] = float(
                (logs[1][-1] - logs[1][-2]) / (logs[0][-1] - logs[0][-2])
            )
    return figures


def _chain_choices(key: str, trajectories: int, budget: float, fewest: int) -> dict[str, tuple[str, tuple]]:
    """The runs of CHAIN_CHOICES[key]: name -> (the shipped run's name, its run), each
    chain printed afresh under its changed switches and its kernel compiled (or
    loaded) before anything is timed, on chain_throughput's workload."""
    from pipeline.bench_flops import count_executed
    from pipeline.engines.numba_engine import kernel_module, run_kernel
    from pipeline.models.registry import REGISTRY

    out = {}
    for (variant, n_links), (choice, changes) in CHAIN_CHOICES[key].items():
        with _printer_settings(changes):
            model = Model(REGISTRY["chain"], variant, n_links)  # its own instance: printed under the changes
            module = kernel_module(model)
            flops = count_executed(model)
        params = model.batch(n=trajectories, lam=np.linspace(0.2, 0.8, trajectories) * 20.05 / n_links**2, mu=0.5)
        y0 = model.initial_state(trajectories)
        dt = 0.2 / n_links
        request = ObservationRequest(64, 0.1, 0.5, 10.0)
        run_kernel(module, model, params, y0, Schedule.from_step(2 * dt, dt).for_batch(trajectories), request)
        steps = max(fewest, int(budget / (trajectories * flops)))
        schedule = Schedule.from_step(steps * dt, dt).for_batch(trajectories)
        shipped = f"chain{n_links}{'' if variant == 'cubic' else '_' + variant}"
        run = (trajectories * steps, partial(run_kernel, module, model, params, y0, schedule, request))
        out[f"{shipped}_{choice}"] = (shipped, run)
    return out


#: The sections of ``run_benchmarks`` after the kernel table (which always runs).
SECTIONS = ("choices", "isa", "startup", "chain", "scaling", "memory", "refinement")
#: The function of each section (quick -> figures).
SECTION_RUNS: dict[str, Callable[[bool], dict[str, float]]] = {
    "choices": kernel_choices, "isa": isa_choices, "startup": startup, "chain": chain_throughput,
    "scaling": scaling, "memory": peak_memory, "refinement": refinement,
}  # fmt: skip


def run_benchmarks(quick: bool = False, sections: tuple[str, ...] = SECTIONS) -> dict:
    """Every figure with its unit, plus the ratios to the baseline and the machine
    (``sections``: which of SECTIONS to run besides the kernel table; the report
    lists them)."""
    unknown = set(sections) - set(SECTIONS)
    if unknown:
        raise ValueError(f"unknown bench sections {sorted(unknown)}; known: {SECTIONS}")
    round_rates: dict[str, list[float]] = {}
    kernel, spreads = kernel_throughput(quick, round_rates)
    baseline = kernel["baseline_numpy_plain"]
    figures = {f"{name}_traj_steps_per_s": value for name, value in kernel.items()}
    figures["kernel_largest_spread"] = max(spreads.values())
    ratios = {
        f"{name}_vs_baseline": value / baseline for name, value in kernel.items() if name != "baseline_numpy_plain"
    }
    for reference in ("bare_numba_fastmath", "bare_numba_strict"):
        if reference in kernel:
            ratios[f"engine_numba_vs_{reference}"] = kernel["engine_numba"] / kernel[reference]
            ratios[f"engine_numba_vs_{reference}_median_of_rounds"] = paired_ratio(
                round_rates, "engine_numba", reference
            )
    peak, description = peak_fraction(kernel)
    figures.update(peak)
    report = {
        "date": date.today().isoformat(),
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "processor": platform.processor(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "isa": description["isa"],
            "cpu_mhz": description["mhz"],
        },
        "workload": {**WORKLOAD, **(QUICK if quick else {})},
        "quick": quick,
        "sections": ["kernel", *sections],
        "figures": figures,
        "ratios": ratios,
        "units": {
            "*_traj_steps_per_s": "trajectory-steps per second per core",
            "study_points_per_second_*": "grid points classified per second",
            "memory_peak_mib": "MiB (peak resident set of the sweep process)",
            "flops_per_step": "floating-point operations of one RK4 step of one trajectory (FMA = 2)",
            "*_gflops*": "GFLOP/s per core",
            "*_peak_fraction": "fraction of the measured FMA peak of one core",
            "*_spread": "1 - best / worst round time of the noisiest run (machine noise)",
            "startup_*_s": "seconds",
            "study_n_jobs_*_share": "fraction of the sweep's wall time (mean over its workers; parent_cpu: ours)",
            "study_n_jobs_*_tail_s": "seconds from the first worker's last chunk to the last worker's",
        },
    }
    for section in SECTIONS:
        if section in sections:
            report["figures"].update(SECTION_RUNS[section](quick))
    report["peak_rss_self_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return report


def format_report(report: dict) -> str:
    """A table for the terminal and the README."""
    lines = [
        f"benchmarks {report['date']} on {report['machine']['cpu_count']} cores "
        f"({report['machine']['platform']}){' [quick]' if report['quick'] else ''}"
    ]
    for name, value in report["figures"].items():
        lines.append(f"  {name:45} {value:14.6g}")
    for name, value in report["ratios"].items():
        lines.append(f"  {name:45} {value:14.2f} x")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m pipeline.bench SECTION... [--quick] [--out FILE]``: only the named
    sections of SECTIONS (no kernel table), e.g. ``scaling`` rerun on a quiet machine;
    prints their figures, and writes them as JSON to FILE when given."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m pipeline.bench", description=main.__doc__)
    parser.add_argument("sections", nargs="+", choices=SECTIONS)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    report = {"date": date.today().isoformat(), "cpu_count": os.cpu_count(), "platform": platform.platform()}
    report |= {"quick": args.quick, "sections": args.sections, "figures": {}}
    for section in args.sections:
        report["figures"].update(SECTION_RUNS[section](args.quick))
    for name, value in report["figures"].items():
        print(f"  {name:45} {value:14.6g}", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
