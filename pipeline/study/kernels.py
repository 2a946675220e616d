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
(nothing will run). numba compiles one function at a time in a process (its
global compiler lock: two threads gained nothing), so when both are missing and
the machine has a second core, the flow compiles in a child process of its own
(``PARALLEL_COMPILE``) while this one compiles the integrator, and is then loaded
from numba's disk cache; a child that fails costs nothing but its time (the kernel
is then compiled here, as without it).
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pipeline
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
    """Those of ``needed_kernels`` that numba's disk cache does not hold yet (none
    asked of the engines when none is needed: the numpy engine runs without numba)."""
    from pipeline.engines.registry import numba_modules

    needed = needed_kernels(config)
    if not needed:
        return ()
    numba_engine, numba_flow = numba_modules()
    models = (config.model.resolve(),)
    cached = {"kernel": numba_engine.kernels_cached, "flow": numba_flow.kernels_cached}
    return tuple(kind for kind in needed if not cached[kind](models))


#: Compile all but the first missing kernel in child processes, side by side with
#: this one, when the machine has more than one core (see the module docstring).
PARALLEL_COMPILE = True
#: Seconds to wait for a child compile once this process's own kernel is done
#: (a two-bar kernel takes ~5 s; a 40-link chain minutes): past it, compile here.
CHILD_TIMEOUT = 1800.0
#: What a child process runs: this process's pipeline first on its path (``python -c``
#: would put its working directory first, where another copy may be), then this
#: process's import path and the model (both pickled on stdin: a model of one's own
#: is found where this process found it, even on a path added at run time), and warm
#: one kernel.
_CHILD = (
    "import pickle, sys; sys.path.insert(0, sys.argv[2]); from pipeline.study.kernels import child_compile; "
    "child_compile(sys.argv[1])"
)


def load_kernels(config: SweepConfig, kinds: tuple[str, ...]) -> None:
    """Compile (or load from the cache) the kernels ``kinds`` of the model of
    ``config``, in that order."""
    load_kernels_of(config.model.resolve(), kinds)


def load_kernels_of(model, kinds: tuple[str, ...]) -> None:
    """Compile (or load from the cache) the kernels ``kinds`` of ``model`` (a Model)."""
    from pipeline.engines.registry import numba_modules

    if not kinds:
        return
    numba_engine, numba_flow = numba_modules()

    warm = {"kernel": numba_engine.warm_up, "flow": numba_flow.warm_up}
    for kind in kinds:
        warm[kind]((model,))


def child_compile(kind: str) -> None:
    """A child process's work (``_CHILD``): the parent's import path and the model
    pickled on stdin, then compile its kernel ``kind``; the parent keeps stdin open
    while it waits, so its end (the parent killed, by any signal) ends the child too,
    not minutes later."""
    import threading

    parent_path = pickle.load(sys.stdin.buffer)
    sys.path[1:1] = [entry for entry in parent_path if entry not in sys.path]
    model = pickle.load(sys.stdin.buffer)

    def exit_with_the_parent() -> None:
        sys.stdin.buffer.read()  # returns at end of file: the parent closed it or died
        os._exit(1)

    threading.Thread(target=exit_with_the_parent, daemon=True).start()
    load_kernels_of(model, (kind,))


def compile_side_by_side(config: SweepConfig, kinds: tuple[str, ...]) -> None:
    """``load_kernels(config, kinds)``, the first kind here and each other in a child
    process at the same time (``PARALLEL_COMPILE``, two or more cores); then every
    kind is loaded here (from numba's disk cache where a child compiled it)."""
    model = config.model.resolve()
    children = _start_children(model, kinds[1:]) if PARALLEL_COMPILE and len(kinds) > 1 else []
    try:
        load_kernels_of(model, kinds[:1])
        for child in children:
            try:
                child.wait(CHILD_TIMEOUT)
            except subprocess.TimeoutExpired:
                child.kill()
    finally:
        for child in children:  # interrupted: no child outlives this process's compile
            if child.poll() is None:
                child.kill()
                child.wait()
            if child.stdin is not None:
                child.stdin.close()
    load_kernels_of(model, kinds[1:])


def _start_children(model, kinds: tuple[str, ...]) -> list[subprocess.Popen]:
    """One child process compiling each of ``kinds`` for ``model``, sharing this
    process's caches; none when there is no core for them or the model cannot be
    sent (a model defined where a child cannot import it)."""
    from pipeline.models.codecache import cache_root

    if _usable_cores() < 2:
        return []
    try:
        message = pickle.dumps(list(sys.path)) + pickle.dumps(model)
    except (pickle.PicklingError, AttributeError, TypeError):
        return []
    env = os.environ | {"PIPELINE_CACHE_DIR": str(cache_root().parent)}
    package_root = str(Path(pipeline.__file__).resolve().parent.parent)
    children = []
    for kind in kinds:
        try:
            child = subprocess.Popen(
                [sys.executable, "-c", _CHILD, kind, package_root],
                stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
            )  # fmt: skip
        except (OSError, ValueError):  # no interpreter to start: this process compiles it
            continue
        try:
            child.stdin.write(message)
            child.stdin.flush()  # stdin stays open: the child ends when it closes
        except OSError:  # the child died at once: this process compiles the kernel
            child.kill()
            child.wait()
            continue
        children.append(child)
    return children


def _usable_cores() -> int:
    """Cores this process may run on (its affinity, where the system tells)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def compile_kernels(
    config: SweepConfig, *, force: bool = False, say: Callable[[str], None] | None = None, cache: bool = True
) -> bool:
    """Compile the numba kernels the sweep of ``config`` needs and numba's cache
    lacks (``missing_kernels``) now, calling ``say(COMPILING)`` first and
    ``say(COMPILED)`` after, when the sweep has chunks to compute (``cache=False``:
    an in-memory sweep, always). True if anything compiled."""
    if cache and not has_pending_chunks(config, force):  # first: a cached rerun imports no engine
        return False
    if not needed_kernels(config):
        return False
    missing = missing_kernels(config)
    if not missing:
        return False
    started = time.perf_counter()
    kernels = f"kernel{'s' if len(missing) > 1 else ''} ({' and '.join(KERNEL_NAMES[kind] for kind in missing)})"
    if say is not None:
        say(COMPILING.format(kernels=kernels, model=config.model.resolve().key))
    compile_side_by_side(config, missing)
    if say is not None:
        say(COMPILED.format(seconds=time.perf_counter() - started))
    return True
