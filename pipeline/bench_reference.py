"""The bench's in-run reference: a bare fused RK4 kernel of a model, no observers.

``bare_kernel_module(model, fastmath)`` prints and loads a numba kernel that does
nothing but Runge-Kutta steps of the model: the same lane code as the engine's
kernel (``model.numba_source()``: ``lane_constants`` and ``rate``, printed from the
Lagrangian), the same stages and sizes (``numba_codegen.kernel_header``, the
printer every kernel of a model shares), the same weighted update
(``numba_codegen.step_update_lines``) and the same blocks of lanes, but no
escape test, no dense output, no observers, no compaction and no early exit. No
physics is written here: the equations are those of the generated lane code, so
the reference and the engine always integrate the same model.

With ``fastmath`` the reference compiles with the engine's flags
(``numba_codegen.FASTMATH``: fused multiply-adds, reassociation, reciprocals);
without, numba's strict IEEE arithmetic (the issue's "plain fused" kernel). Its
throughput is what the engine's kernel is measured against: the engine with all its
observers at 1.0x of it carries its observers for free.

The module goes through the generated-code cache (``pipeline.models.codecache``),
and numba's ``cache=True`` keeps its machine code, as for the engine's kernel.
"""

from __future__ import annotations

import functools
from pathlib import Path
from types import ModuleType

import numpy as np

from pipeline.engines import numba_codegen
from pipeline.engines import numba_engine as _engine  # noqa: F401  (its import sets numba's tuning and alignment)
from pipeline.engines.tableau import RK4, ButcherTableau
from pipeline.models import codecache

#: Rows of the bare kernel's block array: state, constants, DT, stages.
BareLayout = numba_codegen.StepLayout


_TEMPLATE = '''"""Bare RK4 reference kernel of model {key} (no observers), by pipeline.bench_reference: do not edit."""
import math

import numba
import numpy as np

{header}

@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={fastmath})
def _bare(y0, prm, dt, n_steps, y_out):
    """y_out = the state after n_steps RK4 steps of dt from y0 (DIM, n), runs with
    parameters prm (N_PARAMETERS, n); nothing observed, nothing tested."""
    n = y0.shape[1]
    w = np.empty((FIELDS, BLOCK))
    scratch = np.empty(({scratch_shape}))
    for block in range((n + BLOCK - 1) // BLOCK):
        start = block * BLOCK
        width = min(BLOCK, n - start)
        for lane in range(BLOCK):
            g = start + lane if lane < width else start
            for r in range(DIM):
                w[r, lane] = y0[r, g]
            lane_constants(prm[:, g], w, lane, KON)
            w[DT, lane] = dt
        active = width
        for step in range(n_steps):
{stages_code}
            for lane in range(active):
{update_code}
        for lane in range(width):
            for r in range(DIM):
                y_out[r, start + lane] = w[r, lane]
'''


def bare_kernel_source(model, fastmath: bool = True, tableau: ButcherTableau = RK4) -> str:
    """The bare kernel module of ``model`` (see the module docstring)."""
    header = numba_codegen.kernel_header(model, BareLayout, tableau)
    return _TEMPLATE.format(
        key=model.key,
        header=header.text,
        fastmath=numba_codegen.fastmath_flags(fastmath),
        scratch_shape=header.scratch_shape,
        stages_code=header.stages,
        update_code="\n".join(numba_codegen.step_update_lines(header.layout, tableau)),
    )


def bare_kernel_module(model, fastmath: bool = True, tableau: ButcherTableau = RK4) -> ModuleType:
    """The loaded bare kernel module of ``model`` (written to the cache when absent)."""
    tag = codecache.digest(
        [model.key, model.code_digest, numba_codegen.generator_digest(tableau), str(fastmath), _own_digest()]
    )
    stem = f"{model.key}-bare-{'fast' if fastmath else 'strict'}-{tag}"
    return codecache.generated_module(stem, lambda: bare_kernel_source(model, fastmath, tableau))


@functools.cache
def _own_digest() -> str:
    """Digest of this file (the template), read once."""
    return codecache.digest([Path(__file__).read_bytes()])


def bare_rk4(module: ModuleType, model, params, y0: np.ndarray, dt: float, n_steps: int) -> np.ndarray:
    """The state (2N, n) after ``n_steps`` RK4 steps of ``dt`` s by the bare kernel."""
    y0 = np.ascontiguousarray(y0, dtype=np.float64)
    n = y0.shape[1]
    prm = _engine.parameter_rows(model, params)
    if prm.shape[1] != n:
        raise ValueError(f"{prm.shape[1]} parameter points for {n} starts")
    out = np.empty_like(y0)
    module._bare(y0, prm, float(dt), int(n_steps), out)
    return out
