"""Integration engines: the same measurements from different kernels.

An engine integrates a batch and returns the raw observations that the features
are computed from (``RAW_FEATURES`` plus the envelope); it is a function

    engine(model, params, y0, schedule, request, recorder=None) -> dict

``numpy`` is the reference (``pipeline.engines.numpy_engine`` with ``pipeline.engines.observers``);
``numba`` (``pipeline.engines.numba_engine``) fuses stepping and observing into one
compiled loop. ``auto`` takes numba when it can be imported, numpy otherwise.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pipeline.engines.numpy_engine import integrate
from pipeline.engines.observers import Envelope, Recorder, TailMaximum, Turns, ZeroCrossings
from pipeline.engines.request import ObservationRequest
from pipeline.engines.schedule import Schedule
from pipeline.models import Model, Parameters


def raw_features(model: Model) -> tuple[str, ...]:
    """Observations every engine returns besides ``envelope`` (W, n) and the final
    ``y``: the tail amplitude of each coordinate (rad), period (s), crossings,
    escape and decay times (s), and turns (steps in which some velocity reversed)."""
    amplitudes = tuple(f"amplitude_{name}" for name in model.coordinate_names)
    return amplitudes + ("period", "crossings", "escape_time", "decay_time", "turns")


Engine = Callable[..., dict[str, np.ndarray]]


def numpy_engine(
    model: Model,
    params: Parameters,
    y0: np.ndarray,
    schedule: Schedule,
    request: ObservationRequest,
    recorder: Recorder | None = None,
) -> dict[str, np.ndarray]:
    """The reference engine: numpy RK4 with the observers of ``pipeline.engines.observers``."""
    schedule = schedule.for_batch(y0.shape[1])
    envelope = Envelope(request.n_windows, request.decay_ratio, request.decay_windows)
    tail = TailMaximum(request.tail_fraction)
    crossings = ZeroCrossings(request.settle_fraction)
    turns = Turns()
    observers = [envelope, tail, crossings, turns] + ([recorder] if recorder is not None else [])
    outcome = integrate(model, params, y0, schedule, observers, escape_radius=request.escape_radius)
    observed = {
        "y": outcome.y,
        "escape_time": outcome.escape_time,
        "decay_time": outcome.decay_time,
        "envelope": envelope.result()["envelope"],
    }
    observed.update(tail.result())
    observed.update(crossings.result())
    observed.update(turns.result())
    return observed


def numba_installed() -> bool:
    """Whether the numba package is installed, found without importing it (or this
    package's compiled engine, which imports sympy and numba: a fully cached sweep
    only needs the name for its cache key)."""
    import importlib.util

    return importlib.util.find_spec("numba") is not None


ENGINE_NAMES: tuple[str, ...] = ("auto", "numpy", "numba")


class EngineUnavailable(RuntimeError):
    """The numba engine cannot run here (numba missing, or installed but not
    importable); the message is one line saying what to do."""


def numba_modules():
    """(numba_engine, numba_flow), the compiled engine's modules; EngineUnavailable
    (one line) where numba is missing or does not import."""
    if not numba_installed():
        raise EngineUnavailable("engine 'numba' needs the numba package: pip install numba")
    try:
        from pipeline.engines import numba_engine, numba_flow
    except ImportError as err:
        raise EngineUnavailable(
            f"engine 'numba': numba is installed but does not import ({err}); repair it, or set solver.engine: numpy"
        ) from None
    return numba_engine, numba_flow


def get_engine(name: str) -> Engine:
    """The engine called ``name`` ('auto', 'numpy' or 'numba'): 'auto' is numba where
    it is installed (``resolve_engine``), numpy otherwise. A numba that is missing
    (for 'numba') or installed but does not import is EngineUnavailable, not a silent
    numpy run under the name numba."""
    if name == "numpy":
        return numpy_engine
    if name not in ("numba", "auto"):
        raise ValueError(f"unknown engine {name!r}; allowed: {ENGINE_NAMES}")
    if name == "auto" and not numba_installed():
        return numpy_engine
    return numba_modules()[0].numba_engine


def resolve_engine(name: str) -> str:
    """The concrete engine name that ``name`` stands for on this machine (no import)."""
    if name == "auto":
        return "numba" if numba_installed() else "numpy"
    return name
