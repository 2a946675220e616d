"""The compiled engine: Runge-Kutta and the observers fused into one numba loop,
generated per model.

``numba_engine`` has the interface of the numpy reference engine and returns the
same raw observations for any model of N degrees of freedom: final state (2N, n),
escape and decay times (s, NaN if none), envelope (n_windows, n, rad: running
maximum of max_i |q_i|), tail amplitudes of every coordinate (rad), zero-crossing
period of q1 (s) and count. Per-trajectory ``dt`` and ``n_steps``; the stages of
``pipeline.engines.tableau.RK4``; the same escape test and freezing; observers
that keep seeing a frozen state until the longest run of the batch ends. The
kernel may fuse multiply-adds and reassociate (numba fastmath, never 'nnan' or
'ninf'), so the engines agree to rounding (1e-9 relative on runs that are not
chaotic), not to the last bit.

The kernel's source is generated (``pipeline.engines.numba_codegen``): the model's
own lane code, printed from its Lagrangian (``model.numba_source()``), an LDL^T
solve of the mass matrix for N >= 3, and the block loop with the model's sizes and
the tableau's stages as compile-time constants. It is written once per model,
tableau and generator version to the generated-code cache
(``pipeline.models.codecache``), and numba's ``cache=True`` keeps the machine code
beside it, so later processes neither derive nor compile.

Why it is fast: the numpy engine makes many passes over the whole batch per step.
Here trajectories are processed in blocks of ``BLOCK`` lanes (64 for N <= 3). A
block's state, per-run constants, stage slopes and accumulators live in one small
(fields, BLOCK) array that stays in cache, and each step is one loop over the
lanes per stage and one for the update, escape test and observers, whose bodies
have no lane-dependent branches, only selects, so LLVM vectorises them across
trajectories (SIMD). Lanes that escaped, finished or decayed
(``ObservationRequest``) leave the active lanes (compaction: once fewer than half
of them would still step, the done ones are moved behind the rest), and a block
stops once none is left; what the numpy observers would still record from the
frozen states is filled in afterwards. Runs are sorted by length so that a
block's lanes end together. The update loop takes the common case only (no velocity
reverses, q1 does not cross zero upwards, the lane does not escape: the dense
output's peak is the larger end value, turns, crossings and the escape time do not
change); the about 1 in 250 lane-steps where any of these happens are marked and
updated afterwards, one lane at a time, by the full update (``_rare_update``, with
the dense output's divisions), so the SIMD loop carries none of that code
(``numba_codegen.DEFER_RARE``). It tests and records only the new state (the old
one was tested the step before; windows and tails start holding the state they
start from), and counts the lanes still stepping only when that count can change
(see ``numba_codegen``).

The kernel is single-threaded and releases the GIL (``nogil``); parallelism comes
from running batches in separate workers. It is called on a few blocks at a time,
sized to take about ``SLICE_SECONDS``, so that Python sees Ctrl-C between calls.

Tuning: on a host with AVX-512 the kernels are compiled for the CPU model
``TUNING_CPU`` (LLVM's generic AVX2-level x86-64-v3 scheduling, with every feature of
the host still allowed), unless the user chose one with NUMBA_CPU_NAME or
NUMBA_CPU_FEATURES (measured on the hand-fused two-bar kernel: about 17 % faster
than numba's default, the host's own model). The choice is process-wide
(numba.config.CPU_NAME) and takes effect if nothing was compiled with numba before
this module is imported (workers import it afresh).

Alignment: arrays allocated in compiled code are aligned to
``numba_codegen.ARRAY_ALIGNMENT`` bytes (a cache line; numba's default is 32), set
process-wide at import like the tuning, for code compiled afterwards (see that
constant for what it measured).
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from pathlib import Path
from types import ModuleType

import numba
import numpy as np

from pipeline.engines import numba_codegen, windows
from pipeline.engines.tableau import RK4, ButcherTableau
from pipeline.models import codecache

#: The CPU model to compile for on AVX-512 hosts (see the module docstring).
TUNING_CPU = "x86-64-v3"
#: Wall time (s) one kernel call should take: the Python wrapper calls the kernel on
#: as many blocks as fit, so an interrupt acts within about this long.
SLICE_SECONDS = 0.25


def _host_has_avx512() -> bool:
    try:
        return " avx512f" in Path("/proc/cpuinfo").read_text()
    except OSError:
        return False


# numba builds its code generator at the first compilation, reading config.CPU_NAME
# then: nothing has compiled yet when this module is imported by the pipeline.
if numba.config.CPU_NAME is None and numba.config.CPU_FEATURES is None and _host_has_avx512():
    numba.config.CPU_NAME = TUNING_CPU


def align_arrays(alignment: int = numba_codegen.ARRAY_ALIGNMENT) -> None:
    """Make numba align the arrays compiled code allocates (np.empty in a kernel) to
    ``alignment`` bytes, for everything compiled from now on. numba reads it from its
    target context's ``get_preferred_array_alignment`` (not public API: where that
    is missing nothing changes, the kernels only run slower in some processes)."""
    from numba.core import base

    if hasattr(base.BaseContext, "get_preferred_array_alignment"):
        base.BaseContext.get_preferred_array_alignment = lambda context, ty: alignment


align_arrays()


def parameter_rows(model, params) -> np.ndarray:
    """The kernels' parameter array (N_PARAMETERS, n) of the runs ``params`` (every
    compiled kernel of a model takes its parameters so: the integrator, the
    shooting's flow, the bench's bare kernel)."""
    n = len(params)
    rows = [np.broadcast_to(np.asarray(a, dtype=np.float64), (n,)) for a in params.arrays(model.parameter_names)]
    return np.ascontiguousarray(np.stack(rows)) if rows else np.empty((0, n))


def _stem(model, tableau: ButcherTableau = RK4) -> str:
    """The cache name of the kernel module of ``model``: its key and a digest of the
    model's code, the generator (and what it calls) and the tableau."""
    tag = codecache.digest([model.key, model.code_digest, numba_codegen.generator_digest(tableau)])
    return f"{model.key}-numba-{tag}"


def kernel_module(model, tableau: ButcherTableau = RK4) -> ModuleType:
    """The generated kernel module of ``model`` (written to the cache when absent;
    numba compiles ``_integrate`` on its first call, or loads it from its cache)."""
    return codecache.generated_module(_stem(model, tableau), lambda: numba_codegen.kernel_source(model, tableau))


def block_size(model) -> int:
    """Trajectories per block for ``model``."""
    return numba_codegen.block_size(model.n_dof)


#: Trajectories per block of the two-degree-of-freedom models.
BLOCK = numba_codegen.block_size(2)


def numba_engine(model, params, y0: np.ndarray, schedule, request, recorder=None) -> dict[str, np.ndarray]:
    """The observations of the numpy engine from the compiled kernel of ``model``:
    ``y`` (2N, n), ``escape_time`` and ``decay_time`` (n,) s, ``envelope``
    (n_windows, n) rad, ``amplitude_q1`` .. ``amplitude_qN`` rad, ``period`` s,
    ``crossings`` and ``turns`` (int64).

    Recording a trajectory stays with the numpy engine (``recorder`` must be None).
    """
    if recorder is not None:
        raise ValueError("the numba engine does not record trajectories; use the numpy engine")
    return run_kernel(kernel_module(model), model, params, y0, schedule, request)


def run_kernel(module: ModuleType, model, params, y0: np.ndarray, schedule, request) -> dict[str, np.ndarray]:
    """``numba_engine`` with the kernel of a given generated ``module``."""
    dof = model.n_dof
    y0 = np.asarray(y0, dtype=np.float64)
    if y0.ndim != 2 or y0.shape[0] != 2 * dof:
        raise ValueError(f"y0 must have shape (2N, n) = ({2 * dof}, n) for {model.key}, got {y0.shape}")
    n = y0.shape[1]
    schedule = schedule.for_batch(n)
    n_windows = int(request.n_windows)
    if n_windows < 1:
        raise ValueError(f"n_windows must be at least 1, got {n_windows}")
    n_steps = np.asarray(schedule.n_steps, dtype=np.int64)
    if n and n_steps.min() < 1:
        raise ValueError("every trajectory needs at least one step")
    prm = parameter_rows(model, params)
    columns = {
        "y0": y0,
        "prm": prm,
        "dt": np.asarray(schedule.dt, dtype=np.float64),
        "n_steps": n_steps,
        "tail_first": windows.first_step_at(n_steps, 1.0 - request.tail_fraction),
        "settle_first": windows.first_step_at(n_steps, request.settle_fraction),
        "decay_windows": np.broadcast_to(np.asarray(request.decay_windows, dtype=np.int64), (n,)),
    }
    # A block steps until its longest run ends: order the runs by length so that
    # each block's lanes finish together. Every run's result is independent of it.
    # The kernel writes each run's results straight to its batch position.
    unsorted = bool(np.any(np.diff(n_steps) < 0))
    position = np.argsort(n_steps, kind="stable") if unsorted else np.arange(n)
    if unsorted:
        columns = {name: column[..., position] for name, column in columns.items()}
    # Fresh writable C arrays: numba types a read-only array (a broadcast view that is
    # already contiguous, e.g. a per-run decay_windows) apart, and would compile a
    # second kernel inside the sweep after warm_up compiled the first.
    columns = {name: np.array(column, order="C") for name, column in columns.items()}
    out = {
        "y": np.empty((2 * dof, n)),
        "escape_time": np.empty(n),
        "envelope": np.zeros((n_windows, n)),
        "amplitude": np.empty((dof, n)),
        "crossings": np.empty(n, dtype=np.int64),
        "first_time": np.empty(n),
        "last_time": np.empty(n),
        "decay_time": np.empty(n),
        "turns": np.empty(n, dtype=np.int64),
    }
    arguments = (
        columns["y0"], columns["prm"], columns["dt"], columns["n_steps"], columns["tail_first"],
        columns["settle_first"], np.ascontiguousarray(position, dtype=np.int64), columns["decay_windows"],
        float(request.escape_radius), float(request.decay_ratio), n_windows, int(n_steps.max()) if n else 0,
    )  # fmt: skip
    results = (
        out["y"], out["escape_time"], out["envelope"], out["amplitude"],
        out["crossings"], out["first_time"], out["last_time"], out["decay_time"], out["turns"],
    )  # fmt: skip
    # A few blocks per call, as many as take about SLICE_SECONDS (measured as we go;
    # later blocks hold longer runs), so that Python can act on Ctrl-C in between.
    n_blocks = -(-n // module.BLOCK)
    block, chunk = 0, 1
    while block < n_blocks:
        stop = min(block + chunk, n_blocks)
        started = time.perf_counter()
        module._integrate(*arguments, block, stop, *results)
        elapsed = time.perf_counter() - started
        per_block = elapsed / (stop - block)
        block = stop
        chunk = max(1, int(SLICE_SECONDS / per_block)) if per_block > 0 else n_blocks
    # As observers.ZeroCrossings.result.
    count, first_time, last_time = out["crossings"], out["first_time"], out["last_time"]
    with np.errstate(invalid="ignore", divide="ignore"):
        period = np.where(count >= 2, (last_time - first_time) / np.maximum(count - 1, 1), np.nan)
    observed = {
        "y": out["y"],
        "escape_time": out["escape_time"],
        "decay_time": out["decay_time"],
        "envelope": out["envelope"],
    }
    for i, name in enumerate(model.coordinate_names):
        observed[f"amplitude_{name}"] = out["amplitude"][i]
    observed["period"] = period
    observed["crossings"] = count
    observed["turns"] = out["turns"]
    return observed


def _default_models() -> tuple:
    from pipeline.models import get_model

    return (get_model("ziegler", "cubic"), get_model("ziegler", "exact"))


def kernels_cached(models: Iterable) -> bool:
    """Whether the generated-code cache and numba's disk cache already hold the
    kernels of ``models`` (Model objects) for this version of the generator (then
    worker processes load them and the parent need not). Neither derives nor
    compiles. A hint read from numba's cache index (not public API): False whenever
    unsure."""
    try:
        for model in models:
            if not (codecache.cache_root() / f"{_stem(model)}.py").exists():
                return False
            if not bool(kernel_module(model)._integrate._cache._cache_file._load_index()):
                return False
        return True
    except (AttributeError, KeyError, OSError, EOFError, ValueError, TypeError):
        return False


def warm_up(models: Iterable | None = None) -> None:
    """Compile (or load from the cache) the kernels of ``models`` (Model objects;
    default the two ziegler variants) on a tiny batch."""
    from pipeline.engines.request import ObservationRequest
    from pipeline.engines.schedule import Schedule

    request = ObservationRequest(n_windows=4, tail_fraction=0.1, settle_fraction=0.5, escape_radius=2.5)
    schedule = Schedule(np.full(2, 0.1), np.full(2, 10, dtype=np.int64))
    for model in _default_models() if models is None else models:
        numba_engine(model, model.batch(n=2), model.initial_state(2), schedule, request)
