"""Run a sweep: grid -> chunks -> workers -> labelled rows -> one results table.

Chunks are independent batches of grid points. They run through joblib (``loky``
processes by default, ``threads`` in this process, ``sequential`` in-process, or
``dask`` on a distributed cluster through joblib's dask backend). Every finished chunk is kept in a cache
directory keyed by the config's fingerprint (the model included), the engine, a
digest of the numeric code and the model's own code digest (its Lagrangian and the
code generator), so an interrupted sweep resumes where it stopped and a repeated one costs nothing.
Each trajectory's numbers depend on its own inputs only: results are identical
whatever n_jobs, chunk size or backend.
"""

from __future__ import annotations

import hashlib
import os
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

import joblib
import numpy as np

from pipeline import __version__
from pipeline.analysis.linear import linear_label
from pipeline.engines.registry import resolve_engine
from pipeline.study.config import SweepConfig
from pipeline.study.grid import Chunk, batch_inputs, grid_chunks, grid_values
from pipeline.study.simulate import run_batch
from pipeline.study.store import (
    CHUNK_SUFFIX,
    OutputPathError,
    check_output,
    columns_for,
    read_chunks,
    write_chunk,
    write_results,
)

if TYPE_CHECKING:  # not imported at run time: worker processes import this module
    import pandas as pd

#: Name of the folder (beside the output file) that holds chunk caches.
CACHE_FOLDER = ".cache"


@dataclass(frozen=True)
class SweepOutcome:
    """What a sweep produced: the table, where it went, and how it went."""

    frame: pd.DataFrame
    path: Path
    seconds: float
    computed_chunks: int
    cached_chunks: int

    @property
    def runs_per_second(self) -> float:
        """Grid points delivered per second of wall time (cached chunks included)."""
        return len(self.frame) / self.seconds if self.seconds > 0 else float("inf")

    def label_counts(self) -> dict[str, int]:
        return {str(k): int(v) for k, v in self.frame["label"].value_counts(sort=False).items()}

    def metrics(self) -> dict:
        """Deterministic summary numbers (DVC metrics): points and labels."""
        counts = self.label_counts()
        return {
            "points": len(self.frame),
            "labels": counts,
            "undetermined_fraction": counts.get("undetermined", 0) / max(len(self.frame), 1),
            "agreement_with_linear": float(
                ((self.frame["label"] == "stable") == (self.frame["linear_label"] == "stable")).mean()
            ),
        }


def chunk_columns(config: SweepConfig, points: np.ndarray) -> dict[str, np.ndarray]:
    """Run the grid points with flat indices ``points`` and return every results column."""
    model = config.model.resolve()
    values = grid_values(config, points=points)
    params, y0 = batch_inputs(model, values)
    solver = replace(config.solver, engine=resolve_engine(config.solver.engine))
    columns = run_batch(model, params, y0, solver, config.classifier)
    columns.update(values)
    columns["model"] = np.full(points.size, model.variant, dtype=object)
    columns["linear_label"] = linear_label(model, params, columns["linear_abscissa"])
    columns["inferred"] = np.zeros(points.size, dtype=bool)
    return columns


#: The packages and modules whose code determines a chunk's numbers (charts, CLI and
#: the like don't): every source file below them enters the cache digest.
NUMERIC_SOURCES: tuple[str, ...] = (
    "models",
    "engines",
    "classification",
    "analysis",
    "study/simulate.py",
    "study/grid.py",
    "study/sweep.py",
    "study/store.py",
)


@cache
def code_digest() -> str:
    """SHA-256 of the numeric sources: a change there invalidates caches."""
    digest = hashlib.sha256(__version__.encode())
    package = Path(__file__).resolve().parent.parent
    sources: list[Path] = []
    for name in NUMERIC_SOURCES:
        path = package / name
        sources += sorted(path.rglob("*.py")) if path.is_dir() else [path]
    for source in sources:
        if not source.exists():
            continue
        digest.update(str(source.relative_to(package)).encode())
        digest.update(source.read_bytes())
    return digest.hexdigest()


def cache_directory(config: SweepConfig) -> Path:
    """Where the finished chunks of this config live (beside the output file). The
    key: the config's fingerprint (model, axes, fixed values, solver, classifier,
    refinement), the engine, the numeric code and the model's generated-code digest."""
    model = config.model.resolve()
    parts = (config.fingerprint(), resolve_engine(config.solver.engine), code_digest(), model.key, model.code_digest)
    key = hashlib.sha256("|".join(parts).encode()).hexdigest()[:20]
    return config.output.parent / CACHE_FOLDER / f"{config.output.stem}-{key}"


def _compute(config: SweepConfig, chunk: Chunk, path: Path | None) -> tuple[Chunk, dict[str, np.ndarray] | None]:
    """Run a chunk. With ``path`` (workers on this machine) the worker stores the chunk
    itself, so writing Parquet is parallel too; without (a Dask cluster, whose workers
    may not share this disk) the columns travel back to be stored here.
    Top-level so that loky and dask can pickle it; the config and indices travel."""
    columns = chunk_columns(config, chunk.points)
    if path is None:
        return chunk, columns
    write_chunk(path, columns, config.model.resolve())
    return chunk, None


@contextmanager
def _backend(config: SweepConfig) -> Iterator[dict]:
    """joblib settings for the configured backend; a Dask client lives as long as the
    context (a local cluster when no scheduler address is given)."""
    run = config.run
    if run.backend == "dask":
        from distributed import Client, LocalCluster

        if run.scheduler:
            client = Client(run.scheduler)
            cluster = None
        else:
            workers = os.cpu_count() if run.n_jobs == -1 else run.n_jobs
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
            client = Client(cluster)
        try:
            with joblib.parallel_config(backend="dask"):
                yield {"n_jobs": -1}
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    elif run.backend == "loky":
        # One kernel thread per worker: no BLAS or numba oversubscription.
        with joblib.parallel_config(backend="loky", inner_max_num_threads=1):
            yield {"n_jobs": run.n_jobs}
    elif run.backend == "threads":
        # The numba kernel runs without the GIL; features, labels and storing hold it.
        with joblib.parallel_config(backend="threading"):
            yield {"n_jobs": run.n_jobs}
    else:
        yield {"n_jobs": 1}


class ChunkRunner:
    """Computes chunks that are not cached yet, through the configured backend, and
    reads them back. Finished chunks are stored the moment they arrive."""

    def __init__(self, config: SweepConfig, directory: Path, bar, on_chunk: Callable[[Chunk], None] | None):
        self.config, self.directory, self.bar, self.on_chunk = config, directory, bar, on_chunk
        self.computed = self.cached = 0

    def path(self, chunk: Chunk) -> Path:
        return self.directory / f"{chunk.name}{CHUNK_SUFFIX}"

    def run(self, chunks: list[Chunk]) -> pd.DataFrame:
        """The rows of ``chunks``, in their order (computing the missing ones)."""
        pending = [chunk for chunk in chunks if not self.path(chunk).exists()]
        self.cached += len(chunks) - len(pending)
        self.bar.update(sum(chunk.points.size for chunk in chunks) - sum(chunk.points.size for chunk in pending))
        if pending:
            self._compute(pending)
        return read_chunks([self.path(chunk) for chunk in chunks], self.config.model.resolve())

    def _compute(self, pending: list[Chunk]) -> None:
        config = self.config
        local = config.run.backend != "dask"
        in_process = config.run.backend in ("sequential", "threads") or (len(pending) == 1 and local)
        if resolve_engine(config.solver.engine) == "numba":
            from pipeline.engines.numba_engine import kernels_cached, warm_up

            models = (config.model.resolve(),)
            # Compile (or load) the kernel here when this process runs it, or when it
            # is not compiled yet: worker processes then load the cache instead of all
            # compiling at once. Otherwise they load it themselves (0.4 s saved).
            if in_process or not kernels_cached(models):
                warm_up(models)
        if config.run.backend == "sequential" or (len(pending) == 1 and local):
            self._store(_compute(config, chunk, self.path(chunk)) for chunk in pending)
            return
        with _backend(config) as settings:
            parallel = joblib.Parallel(return_as="generator_unordered", **settings)
            self._store(parallel(joblib.delayed(_compute)(config, c, self.path(c) if local else None) for c in pending))

    def _store(self, results) -> None:
        for chunk, columns in results:
            if columns is not None:
                write_chunk(self.path(chunk), columns, self.config.model.resolve())
            self.computed += 1
            self.bar.update(chunk.points.size)
            self.bar.set_postfix_str(f"chunks {self.computed + self.cached}")
            if self.on_chunk is not None:
                self.on_chunk(chunk)


def run_sweep(
    config: SweepConfig,
    *,
    force: bool = False,
    progress: bool | None = None,
    on_chunk: Callable[[Chunk], None] | None = None,
    inputs: tuple = (),
) -> SweepOutcome:
    """Run (or resume) the sweep of ``config`` and write its Parquet file atomically.

    ``force`` drops the cached chunks first. ``progress``: a tqdm bar on stderr
    (default: only when stderr is a terminal). ``on_chunk(chunk)`` is called after
    every chunk is stored (tests use it to interrupt a sweep). ``inputs``: files the
    output must not replace (the config file); the output path is checked first
    (``store.check_output``: OutputPathError, nothing computed). With ``refine.levels``
    > 0 the grid is refined adaptively (``pipeline.study.refine``).
    """
    from tqdm import tqdm

    from pipeline.study.refine import refined_frame

    began = time.perf_counter()
    check_output(config.output, "results", force=force, inputs=inputs)  # before any work
    directory = cache_directory(config)
    if force and directory.exists():
        for stale in directory.glob(f"*{CHUNK_SUFFIX}"):
            stale.unlink()
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputPathError(f"{config.output}: cannot make its chunk cache {directory} ({err.strerror})") from None
    show = sys.stderr.isatty() if progress is None else progress
    with tqdm(total=config.n_points, unit="run", disable=not show, file=sys.stderr, smoothing=0.1) as bar:
        runner = ChunkRunner(config, directory, bar, on_chunk)
        if config.refine.levels > 0:
            frame = refined_frame(config, runner)
        else:
            frame = runner.run(grid_chunks(config.n_points, config.run.chunk_size))
    frame = frame[list(columns_for(config.model.resolve()))]
    path = write_results(frame, config.output, config.to_dict())
    return SweepOutcome(frame, path, time.perf_counter() - began, runner.computed, runner.cached)
