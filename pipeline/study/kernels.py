"""Compile the numba kernels of a sweep before the sweep starts, and say so.

A sweep with the numba engine runs two compiled kernels of its model: the
integrator with its observers (``numba_engine``) and, when it certifies limit
cycles (``solver.certify``), the shooting's RK4 flow (``numba_flow``). numba
compiles each the first time it runs (two bars: about 8 s and 5 s on this machine;
afterwards its disk cache loads them in a fraction of a second). Done inside the
sweep, that time sits at 0 % of the progress bar and spoils its ETA; done here,
first, the caller can say it is compiling and the bar starts after it. Only what
the study needs and the cache lacks is compiled: nothing when the engine is numpy,
when the kernels are cached already, or when every chunk of the sweep is cached
(nothing will run). numba compiles one function at a time (its global compiler
lock), so the two compile one after the other.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from pipeline.study.config import SweepConfig

#: What a caller says before numba compiles a model's kernel for the first time
#: (measured on 2 cores: two bars about 10 s, a chain of 3-5 links up to a minute
#: on a loaded machine; the time is said afterwards, so no estimate is promised).
COMPILING = "compiling the numba {kernels} of {model} (once per model; numba caches it on disk)"
#: ... and after it.
COMPILED = "compiled in {seconds:.1f} s"


def has_pending_chunks(config: SweepConfig, force: bool = False) -> bool:
    """Whether the sweep of ``config`` will compute anything: not if every chunk of
    a plain grid is in its cache directory already (a refined grid's chunks are
    known only as it runs: assumed pending), always with ``force``."""
    if force:
        return True
    try:
        from pipeline.study.grid import grid_chunks
        from pipeline.study.sweep import cache_directory

        directory = cache_directory(config)
        if config.refine.levels > 0 or not directory.is_dir():
            return True
        cached = {path.stem for path in directory.iterdir()}
        return any(chunk.name not in cached for chunk in grid_chunks(config.n_points, config.run.chunk_size))
    except (ImportError, AttributeError, OSError):  # the sweep's cache layout changed: assume work
        return True


#: What each compiled kernel is called in COMPILING.
KERNEL_NAMES = {"kernel": "integrator", "flow": "shooting flow"}


def needed_kernels(config: SweepConfig) -> tuple[str, ...]:
    """The compiled kernels a sweep of ``config`` runs: none with the numpy engine,
    else 'kernel' (the integrator) and, when it certifies cycles, 'flow'."""
    from pipeline.engines.registry import resolve_engine

    if resolve_engine(config.solver.engine) != "numba":
        return ()
    return ("kernel", "flow") if config.solver.certify else ("kernel",)


def missing_kernels(config: SweepConfig) -> tuple[str, ...]:
    """Those of ``needed_kernels`` that numba's disk cache does not hold yet."""
    from pipeline.engines import numba_engine, numba_flow

    models = (config.model.resolve(),)
    cached = {"kernel": numba_engine.kernels_cached, "flow": numba_flow.kernels_cached}
    return tuple(kind for kind in needed_kernels(config) if not cached[kind](models))


def load_kernels(config: SweepConfig, kinds: tuple[str, ...]) -> None:
    """Compile (or load from the cache) the kernels ``kinds`` of the model of
    ``config``, in that order."""
    from pipeline.engines import numba_engine, numba_flow

    models = (config.model.resolve(),)
    warm = {"kernel": numba_engine.warm_up, "flow": numba_flow.warm_up}
    for kind in kinds:
        warm[kind](models)


def compile_kernels(
    config: SweepConfig, *, force: bool = False, say: Callable[[str], None] | None = None, cache: bool = True
) -> bool:
    """Compile the numba kernels the sweep of ``config`` needs and numba's cache
    lacks (``missing_kernels``) now, calling ``say(COMPILING)`` first and
    ``say(COMPILED)`` after, when the sweep has chunks to compute (``cache=False``:
    an in-memory sweep, always). True if anything compiled."""
    if not needed_kernels(config):
        return False
    if cache and not has_pending_chunks(config, force):
        return False
    missing = missing_kernels(config)
    if not missing:
        return False
    started = time.perf_counter()
    kernels = f"kernel{'s' if len(missing) > 1 else ''} ({' and '.join(KERNEL_NAMES[kind] for kind in missing)})"
    if say is not None:
        say(COMPILING.format(kernels=kernels, model=config.model.resolve().key))
    load_kernels(config, missing)
    if say is not None:
        say(COMPILED.format(seconds=time.perf_counter() - started))
    return True
