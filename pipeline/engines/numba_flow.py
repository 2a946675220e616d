"""The compiled RK4 flow of the limit-cycle shooting (``pipeline.analysis.periodic``).

``flow_module(model)`` prints and loads a numba kernel ``_flow`` that does what
``periodic._rk4`` does in numpy: ``steps`` classical RK4 steps from the states y
(2N, m), each run with its own step h (the shooting gives each run the step T / M),
returning the end states and, when asked, the states at the last ``record`` + 1 step
points of the first ``record_lanes`` runs (the path ``periodic`` measures the
oscillation, the period, the first return and the Hermite peaks from; its numpy
algorithms are unchanged, they only get the path from compiled code).

No physics is written here, as in ``pipeline.bench_reference``: the kernel is the
model's own lane code (``model.numba_source()``: ``lane_constants`` and ``rate``,
printed from the Lagrangian), the engine's stages and, for N >= 3, LDL^T solve with
the sizes and row constants they use (one printer for every kernel of a model:
``numba_codegen.kernel_header``), the engine's plain weighted update
(``numba_codegen.step_update_lines``), in blocks of ``numba_codegen.block_size`` lanes, compiled with
the engine's fastmath flags (fused multiply-adds: the numpy flow to rounding, not to
the last bit; the models issue's rule is 1e-9 relative, measured ~1e-15 over 300
steps). No escape test and no freezing: a run that blows up ends non-finite, as in
numpy, and ``periodic`` marks it failed.

Every lane of a block is stepped, the padding lanes of the last block copying its
first run, so that every run goes through the same (vectorised) instructions
wherever it sits in its batch: a run's numbers do not depend on the batch it is in,
to the last bit.

The module is cached by a digest of the model's code, the engine's generator and
this file (``pipeline.models.codecache``), numba's ``cache=True`` keeps the machine
code beside it (``warm_up`` compiles or loads it ahead). The kernel runs a few blocks
per call (about ``numba_engine.SLICE_SECONDS`` each), so that Python sees Ctrl-C
between calls. The stage code and the names it expects the kernel to define (such
as the stage tables) come from ``numba_codegen.kernel_header``, shared with the
engine's kernel and ``pipeline.bench_reference``, so a change there is followed here.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path
from types import ModuleType

import numpy as np

from pipeline.engines import numba_codegen
from pipeline.engines import numba_engine as _engine  # its import sets numba's CPU tuning
from pipeline.engines.tableau import RK4, ButcherTableau
from pipeline.models import Model, Parameters, codecache

#: Rows of the flow kernel's block array: state, constants, DT, stages.
FlowLayout = numba_codegen.StepLayout


_TEMPLATE = '''"""RK4 flow kernel of model {key} for the shooting, by pipeline.engines.numba_flow: do not edit."""
import math

import numba
import numpy as np

{header}

@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={fastmath})
def _flow(y0, prm, dt, n_steps, record, record_lanes, block_from, block_to, y_out, path_out):
    """Blocks block_from .. block_to - 1 of the batch: y_out (DIM, n) = the states after
    n_steps RK4 steps of dt (n,) s from y0 (DIM, n), runs with parameters prm
    (N_PARAMETERS, n); path_out (record + 1, DIM, record_lanes) = the states of the first
    record_lanes runs at the last record + 1 step points (untouched when record = 0)."""
    n = y0.shape[1]
    first = n_steps - record  # the step point stored in path_out[0]
    w = np.empty((FIELDS, BLOCK))
    scratch = np.empty(({scratch_shape}))
    for block in range(block_from, block_to):
        start = block * BLOCK
        width = min(BLOCK, n - start)
        recorded = min(width, max(record_lanes - start, 0)) if record > 0 else 0
        for lane in range(BLOCK):
            g = start + lane if lane < width else start
            for r in range(DIM):
                w[r, lane] = y0[r, g]
            lane_constants(prm[:, g], w, lane, KON)
            w[DT, lane] = dt[g]
        if recorded and first == 0:
            for r in range(DIM):
                for lane in range(recorded):
                    path_out[0, r, start + lane] = w[r, lane]
        active = BLOCK  # every lane steps: the same instructions for every run
        for step in range(n_steps):
{stages_code}
            for lane in range(active):
{update_code}
            k = step + 1 - first
            if recorded and k >= 0:
                for r in range(DIM):  # lanes innermost: contiguous stores
                    for lane in range(recorded):
                        path_out[k, r, start + lane] = w[r, lane]
        for lane in range(width):
            for r in range(DIM):
                y_out[r, start + lane] = w[r, lane]
'''


def flow_source(model: Model, tableau: ButcherTableau = RK4) -> str:
    """The flow kernel module of ``model`` (see the module docstring)."""
    header = numba_codegen.kernel_header(model, FlowLayout, tableau)
    return _TEMPLATE.format(
        key=model.key,
        header=header.text,
        fastmath=numba_codegen.fastmath_flags(),
        scratch_shape=header.scratch_shape,
        stages_code=header.stages,
        update_code="\n".join(numba_codegen.step_update_lines(header.layout, tableau)),
    )


@functools.cache
def _own_digest() -> str:
    """Digest of this file (the template), read once."""
    return codecache.digest([Path(__file__).read_bytes()])


def _stem(model: Model, tableau: ButcherTableau = RK4) -> str:
    """The cache name of the flow module of ``model``: its key and a digest of the
    model's code, the engine's generator, the tableau and this file."""
    tag = codecache.digest([model.key, model.code_digest, numba_codegen.generator_digest(tableau), _own_digest()])
    return f"{model.key}-flow-{tag}"


def flow_module(model: Model, tableau: ButcherTableau = RK4) -> ModuleType:
    """The loaded flow kernel module of ``model`` (written to the cache when absent;
    numba compiles ``_flow`` at its first call, or loads it from its own cache)."""
    return codecache.generated_module(_stem(model, tableau), lambda: flow_source(model, tableau))


def parameter_rows(model: Model, params: Parameters) -> np.ndarray:
    """The kernel's parameter array (N_PARAMETERS, n) of the runs ``params``, as the
    integrator's (``numba_engine.parameter_rows``)."""
    return _engine.parameter_rows(model, params)


def rk4(
    module: ModuleType,
    prm: np.ndarray,
    y: np.ndarray,
    h: np.ndarray,
    steps: int,
    record: int = 0,
    record_lanes: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(y after ``steps`` RK4 steps of h (m,) s from y (D, m), the states of the first
    ``record_lanes`` runs (all by default) at the last ``record`` + 1 step points
    (record + 1, D, record_lanes); empty when record = 0): ``periodic._rk4`` by the
    compiled kernel of ``module`` (``flow_module``), runs with parameters prm
    (``parameter_rows``)."""
    # Fresh writable C arrays: one compiled signature (numba types read-only arrays apart).
    y = np.array(y, dtype=np.float64, order="C")
    dim, m = y.shape
    if not 0 <= record <= steps:
        raise ValueError(f"record must lie in [0, steps = {steps}], got {record}")
    lanes = m if record_lanes is None else min(int(record_lanes), m)
    h = np.array(np.broadcast_to(np.asarray(h, dtype=np.float64), (m,)))
    prm = np.array(prm, dtype=np.float64, order="C")
    end = np.empty_like(y)
    path = np.empty((record + 1, dim, lanes)) if record else np.empty((0, dim, lanes))
    out_path = path if record else np.empty((1, dim, 1))
    n_blocks = -(-m // module.BLOCK)
    block, chunk = 0, 1
    while block < n_blocks:
        stop = min(block + chunk, n_blocks)
        started = time.perf_counter()
        module._flow(y, prm, h, int(steps), int(record), lanes, block, stop, end, out_path)
        per_block = (time.perf_counter() - started) / (stop - block)
        block = stop
        chunk = max(1, int(_engine.SLICE_SECONDS / per_block)) if per_block > 0 else n_blocks
    return end, path


def kernels_cached(models) -> bool:
    """Whether the generated-code cache and numba's disk cache already hold the flow
    kernels of ``models`` (as ``numba_engine.kernels_cached`` for the integrator;
    False whenever unsure)."""
    try:
        for model in models:
            # The file first: without it nothing is compiled, and printing it costs.
            if not (codecache.cache_root() / f"{_stem(model)}.py").exists():
                return False
            if not bool(flow_module(model)._flow._cache._cache_file._load_index()):
                return False
        return True
    except (AttributeError, KeyError, OSError, EOFError, ValueError, TypeError):
        return False


def warm_up(models) -> None:
    """Compile (or load from the cache) the flow kernels of ``models`` (Model objects)
    on a tiny batch, e.g. before a sweep that certifies cycles starts its workers."""
    for model in models:
        params = model.batch(n=1)
        rk4(flow_module(model), parameter_rows(model, params), model.initial_state(1), np.array([0.01]), 2, 1)
