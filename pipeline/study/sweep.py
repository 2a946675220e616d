"""Run a sweep: grid -> chunks -> workers -> labelled rows -> one results table.

Chunks are independent batches of grid points. They run through joblib (``loky``
processes by default, ``threads`` in this process, ``sequential`` in-process, or
``dask`` on a distributed cluster through joblib's dask backend). Every finished
chunk is kept in a cache directory keyed by the config's fingerprint (the model
included), the engine, a digest of the numeric code and the model's own code digest
(its Lagrangian and the code generator), so an interrupted sweep resumes where it
stopped and a repeated one costs nothing. Each trajectory's numbers depend on its
own inputs only: results are identical whatever n_jobs, chunk size or backend.

A chunk without a cached file first takes the rows other caches of the same *point
key* (``point_key``: the cache key without the grid) hold for its points, bit for
bit the same parameter and initial values (``pipeline.study.reuse``), and computes
only the rest, as one batch: a finer grid reruns only its new points.

Nothing on disk is trusted: a cached chunk is used only after ``pipeline.study.chunks``
has checked it against its claim, its checksum and the grid; a damaged one is said
on stderr and recomputed. One run at a time holds a cache (``cache_lock``). Workers
end when the sweep dies (``watch_parent``). The results file is streamed chunk by
chunk (``store.ResultsWriter``) after each row is checked to be its grid point's,
once (``Tally``), so memory does not grow with the grid.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

import joblib
import numpy as np
import pyarrow as pa

from pipeline import __version__
from pipeline.analysis.linear import linear_label
from pipeline.classification.classify import LABELS
from pipeline.engines.registry import resolve_engine
from pipeline.study.budget import check_step_budget
from pipeline.study.chunks import CHUNK_SUFFIX, ChunkClaim, ChunkError, check_rows, read_chunk, remove, write_chunk
from pipeline.study.config import ConfigError, SweepConfig
from pipeline.study.cycle_status import CYCLE_STATUSES
from pipeline.study.grid import Chunk, axis_columns, batch_inputs, grid_chunks, grid_values
from pipeline.study.kernels import load_kernels, missing_kernels, needed_kernels
from pipeline.study.reuse import PointReuse, assemble, write_index
from pipeline.study.simulate import run_batch
from pipeline.study.store import (
    LINEAR_LABELS,
    OutputPathError,
    ResultsWriter,
    check_output,
    chunk_schema,
    columns_for,
    config_source,
    read_frame,
    to_table,
)
from pipeline.study.timing import ChunkClock, ChunkTiming

if TYPE_CHECKING:  # not imported at run time: worker processes import this module
    import pandas as pd

#: Name of the folder (beside the output file) that holds chunk caches.
CACHE_FOLDER = ".cache"
#: The lock file inside a cache directory: one run at a time uses a cache.
LOCK_NAME = ".lock"
#: Seconds between a worker's checks that the sweep that started it is alive.
WATCH_SECONDS = 0.5
#: Exit status of a worker that outlived its sweep.
ORPHAN_EXIT = 70
#: At most this many workers per core of the machine (run.n_jobs is refused above).
MAX_JOBS_PER_CPU = 4
#: Up to this many grid points the outcome reads its frame at once; above, the
#: frame is read from the results file when first asked for (it needs memory
#: for the whole table, which the sweep itself never does).
EAGER_FRAME_POINTS = 2_000_000


class SweepIntegrityError(RuntimeError):
    """The sweep's rows are not one per grid point (a bug, never bad input): nothing
    is written. ``str()`` is one line."""


class CacheBusyError(OutputPathError):
    """Another live run holds the chunk cache (given up after ``lock_timeout``)."""


@dataclass(frozen=True)
class SweepOutcome:
    """What a sweep produced: where the table went, how many points and labels, and
    how it went. ``frame`` is the table (read from the written file)."""

    path: Path
    seconds: float
    computed_chunks: int
    cached_chunks: int
    points: int
    labels: dict[str, int]
    agreeing: int  # rows whose label and linear_label agree on "stable"
    reused_chunks: int = 0  # chunks made wholly of rows reused from other caches
    computed_points: int = 0  # grid points integrated by this run
    reused_points: int = 0  # grid points whose rows came from other caches (pipeline.study.reuse)
    cached_points: int = 0  # grid points whose rows this study's own cache held
    #: Each computed chunk's worker, start and stop (``pipeline.study.timing``), and the
    #: sweep's own start and end on the same clock (``time.monotonic``, s).
    chunk_timings: tuple[ChunkTiming, ...] = field(default=(), repr=False, compare=False)
    clock_span: tuple[float, float] = field(default=(0.0, 0.0), repr=False, compare=False)
    _frame: list = field(default_factory=list, repr=False, compare=False)  # [] until read
    #: Rows per ``cycle_status`` (the shooting's outcome; 'too_long': not shot, too costly).
    cycle_statuses: dict[str, int] = field(default_factory=dict)

    @property
    def frame(self) -> pd.DataFrame:
        if not self._frame:
            self._frame.append(read_frame(self.path))
        return self._frame[0]

    @property
    def runs_per_second(self) -> float:
        """Grid points delivered per second of wall time (cached chunks included)."""
        return self.points / self.seconds if self.seconds > 0 else float("inf")

    @property
    def computed_per_second(self) -> float:
        """Grid points integrated by this run per second of wall time."""
        return self.computed_points / self.seconds if self.seconds > 0 else float("inf")

    @property
    def inferred_points(self) -> int:
        """Grid points refinement filled from their cell's corners (not run)."""
        return self.points - self.computed_points - self.reused_points - self.cached_points

    def label_counts(self) -> dict[str, int]:
        return dict(self.labels)

    def summary(self) -> str:
        """One line on what was written and how: computed, reused from other studies'
        caches, found in this one's (a run that computed nothing says so, with no rate)."""
        head = f"wrote {self.path}: {self.points} runs"
        inferred = f", {self.inferred_points} inferred by refinement" if self.inferred_points else ""
        if self.computed_points == 0:
            parts = [f"{n} {what}" for n, what in ((self.reused_points, "reused from earlier runs' chunks"),
                                                   (self.cached_points, "from this study's cache")) if n]  # fmt: skip
            said = ", ".join(parts) or "empty grid"
            return f"{head}, nothing computed ({said}{inferred}; --force recomputes) in {self.seconds:.1f} s"
        chunks = (
            f"chunks: {self.computed_chunks} computed, {self.reused_chunks} made whole of reused rows, "
            f"{self.cached_chunks} cached"
        )
        return (
            f"{head} in {self.seconds:.1f} s: {self.computed_points} computed ({self.computed_per_second:.1f} runs/s), "
            f"{self.reused_points} reused from earlier runs' chunks, {self.cached_points} from this study's cache"
            f"{inferred} ({chunks})"
        )

    def metrics(self) -> dict:
        """Summary numbers (DVC metrics): points, labels and agreement with the linear
        labels. Deterministic: how the points were obtained (computed, reused, cached)
        depends on the caches found, so it is in ``summary()``, not here."""
        counts = self.label_counts()
        return {
            "points": self.points,
            "labels": counts,
            "undetermined_fraction": counts.get("undetermined", 0) / max(self.points, 1),
            "agreement_with_linear": self.agreeing / self.points if self.points else float("nan"),
        }


class Tally:
    """Checks, while the rows stream past, that they are the grid's points each
    exactly once, and counts labels, agreement with the linear label and the
    shooting's outcomes (``cycle_status``)."""

    def __init__(self, n_points: int) -> None:
        self.seen = np.zeros(n_points, dtype=bool)
        self.labels = np.zeros(len(LABELS), dtype=np.int64)
        self.statuses = np.zeros(len(CYCLE_STATUSES), dtype=np.int64)
        self.agreeing = 0

    def add(self, table: pa.Table) -> None:
        points = table.column("point").to_numpy()
        if points.size and (points.min() < 0 or points.max() >= self.seen.size):
            raise SweepIntegrityError(f"rows of points outside the grid of {self.seen.size} points")
        if np.unique(points).size != points.size or self.seen[points].any():
            raise SweepIntegrityError("a grid point has more than one row; nothing written")
        self.seen[points] = True
        label, linear = (_codes(table, name) for name in ("label", "linear_label"))
        self.labels += np.bincount(label, minlength=len(LABELS))[: len(LABELS)]
        statuses = len(CYCLE_STATUSES)
        self.statuses += np.bincount(_codes(table, "cycle_status"), minlength=statuses)[:statuses]
        stable = LABELS.index("stable")
        self.agreeing += int(np.count_nonzero((label == stable) == (linear == LINEAR_LABELS.index("stable"))))

    def check(self) -> None:
        missing = int(self.seen.size - np.count_nonzero(self.seen))
        if missing:
            raise SweepIntegrityError(f"{missing} of {self.seen.size} grid points have no row; nothing written")

    def counts(self) -> dict[str, int]:
        return {label: int(count) for label, count in zip(LABELS, self.labels, strict=True)}

    def status_counts(self) -> dict[str, int]:
        return {status: int(count) for status, count in zip(CYCLE_STATUSES, self.statuses, strict=True)}


def _codes(table: pa.Table, name: str) -> np.ndarray:
    """The category codes of a dictionary column (fixed category order)."""
    pieces = [piece.indices.to_numpy(zero_copy_only=False) for piece in table.column(name).chunks]
    return np.concatenate(pieces).astype(np.int64) if pieces else np.zeros(0, np.int64)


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
    "study/chunks.py",
    "study/reuse.py",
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


def cache_key(config: SweepConfig) -> str:
    """SHA-256 (hex) of what a chunk's numbers depend on: the config's fingerprint
    (model, axes, fixed values, solver, classifier, refinement), the engine, the
    numeric code and the model's generated-code digest. Every chunk file carries it."""
    model = config.model.resolve()
    parts = (config.fingerprint(), resolve_engine(config.solver.engine), code_digest(), model.key, model.code_digest)
    return hashlib.sha256("|".join(parts).encode()).hexdigest()


def point_key(config: SweepConfig) -> str:
    """SHA-256 (hex) of what a row's numbers depend on besides the point's own
    parameter and initial values: the model section, the solver (with the engine
    resolved), the classifier, the numeric code and the model's key and generated-code
    digest. Not the grid, the fixed values (each row holds every value), the
    refinement (inferred rows are never cached) nor the run settings. Rows of caches
    with equal point keys and bit-identical values are interchangeable
    (``pipeline.study.reuse``)."""
    model = config.model.resolve()
    resolved = config.to_dict()
    solver = {**resolved["solver"], "engine": resolve_engine(config.solver.engine)}
    payload = {"model": resolved["model"], "solver": solver, "classifier": resolved["classifier"]}
    canonical = json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False)
    parts = (canonical, code_digest(), model.key, model.code_digest)
    return hashlib.sha256("|".join(parts).encode()).hexdigest()


def cache_directory(config: SweepConfig) -> Path:
    """Where the finished chunks of this config live (beside the output file), named
    by its ``cache_key``."""
    return config.output.parent / CACHE_FOLDER / f"{config.output.stem}-{cache_key(config)[:20]}"


_watchdog_started = threading.Lock()
_watched: list[int] = []


def watch_parent(sweep_pid: int | None) -> None:
    """In a worker process: start (once) a daemon thread that ends the process when
    the sweep process ``sweep_pid`` is gone (its parent changed, or ``sweep_pid``
    no longer exists), within WATCH_SECONDS. loky keeps idle workers for minutes and
    nothing ends them when their parent is killed; this does. In the sweep's own
    process (sequential, threads), or with ``sweep_pid`` None, it does nothing."""
    if sweep_pid is None or sweep_pid == os.getpid():
        return
    with _watchdog_started:
        if _watched:
            return
        _watched.append(sweep_pid)
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(WATCH_SECONDS)
            if os.getppid() != parent or not _alive(sweep_pid):
                os._exit(ORPHAN_EXIT)

    threading.Thread(target=watch, name="pipeline-parent-watch", daemon=True).start()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _compute(
    config: SweepConfig,
    chunk: Chunk,
    path: Path | None,
    key: str,
    sweep_pid: int | None,
    reused: pa.Table | None = None,
    rows_key: str = "",
) -> tuple[Chunk, pa.Table | None, ChunkTiming]:
    """Run a chunk. With ``path`` (workers on this machine) the worker stores the chunk
    itself (as chunk ``key``'s, of point key ``rows_key``), so writing is parallel
    too; without (a Dask cluster, whose workers may not share this disk) the table
    travels back to be stored here. Top-level so that loky and dask can pickle it;
    the config and indices travel. ``sweep_pid``: the sweep's process, which a
    worker outlives by at most WATCH_SECONDS (None: a cluster's worker, not
    watched). ``reused``: rows of some of the chunk's points from other caches; only
    the other points are run (as one batch) and the chunk is stored whole. The
    ChunkTiming says when and where it ran (the storing included)."""
    watch_parent(sweep_pid)
    clock = ChunkClock(chunk.name)
    model = config.model.resolve()
    points = chunk.points
    if reused is not None:
        points = points[~np.isin(points, reused.column("point").to_numpy())]
    if reused is not None and points.size == 0:  # every point found meanwhile
        table = reused
    else:
        table = to_table(chunk_columns(config, points), model)
        if reused is not None:
            table = assemble(chunk.points, reused, table)
    if path is None:
        return chunk, table, clock.done()
    write_chunk(path, table, ChunkClaim(chunk.name, key, chunk.points, rows_key))
    return chunk, None, clock.done()


#: Seconds to wait for the dask scheduler of ``run.scheduler`` to answer (distributed's
#: default is 30): a scheduler that is up answers in milliseconds, and a wrong address
#: should be said, not waited for.
SCHEDULER_CONNECT_TIMEOUT = 10.0


class SchedulerUnreachable(OSError):
    """The dask scheduler at run.scheduler did not answer when the sweep connected
    (an OSError, as distributed's own; one that fails later, mid-sweep, is not this)."""

    def __init__(self, address: str, cause: OSError):
        super().__init__(str(cause) or type(cause).__name__)
        self.address = address
        self.cause = cause


@contextmanager
def _backend(config: SweepConfig, n_jobs: int) -> Iterator[dict]:
    """joblib settings for the configured backend with ``n_jobs`` workers; a Dask
    client lives as long as the context (a local cluster when no scheduler address
    is given)."""
    run = config.run
    if run.backend == "dask":
        from distributed import Client, LocalCluster

        if run.scheduler:
            try:
                client = Client(run.scheduler, timeout=SCHEDULER_CONNECT_TIMEOUT)
            except OSError as err:  # distributed's TimeoutError and CommClosedError are OSErrors
                raise SchedulerUnreachable(run.scheduler, err) from err
            cluster = None
        else:
            cluster = LocalCluster(n_workers=n_jobs, threads_per_worker=1, processes=True, dashboard_address=None)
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
            yield {"n_jobs": n_jobs}
    elif run.backend == "threads":
        # The numba kernel runs without the GIL; features, labels and storing hold it.
        with joblib.parallel_config(backend="threading"):
            yield {"n_jobs": n_jobs}
    else:
        yield {"n_jobs": 1}


def job_limit() -> int:
    """The most workers a sweep may start on this machine (MAX_JOBS_PER_CPU per core)."""
    return MAX_JOBS_PER_CPU * (os.cpu_count() or 1)


def workers(config: SweepConfig, pending: int) -> int:
    """Workers to start for ``pending`` chunks: run.n_jobs (-1: every core), never
    more than there are chunks. Raises ConfigError when run.n_jobs exceeds
    ``job_limit()`` (a Dask cluster at a scheduler address sizes itself)."""
    n_jobs = config.run.n_jobs
    limit = job_limit()
    remote = config.run.backend == "dask" and config.run.scheduler
    if n_jobs > limit and not remote:
        raise ConfigError(
            str(config.source or "<config>"), "run.n_jobs", f"{n_jobs} workers on a machine of "
            f"{os.cpu_count()} cores", f"-1 (every core) or 1 to {limit} ({MAX_JOBS_PER_CPU} per core)",
        )  # fmt: skip
    wanted = (os.cpu_count() or 1) if n_jobs == -1 else n_jobs
    return max(1, min(wanted, pending))


class ChunkRunner:
    """Computes the chunks that have no intact cached file, through the configured
    backend, and gives their rows back checked (``chunks.read_chunk``,
    ``chunks.check_rows``). A cached file that fails a check is said on stderr (one
    line), removed and recomputed; it is never used."""

    def __init__(
        self,
        config: SweepConfig,
        directory: Path,
        bar,
        on_chunk: Callable[[Chunk], None] | None,
        reuse: PointReuse | None = None,
    ):
        self.config, self.directory, self.bar, self.on_chunk = config, directory, bar, on_chunk
        self.model = config.model.resolve()
        self.key = cache_key(config)
        self.rows_key = point_key(config)
        self.reuse = reuse
        self.computed = self.cached = self.reused = 0  # chunks
        self.computed_points = self.reused_points = self.cached_points = 0
        self._found_cached: set[str] = set()  # chunks counted as found intact in this study's cache
        self._reused_rows: dict[str, int] = {}  # chunk name -> its rows from other caches
        self.timings: list[ChunkTiming] = []  # of every chunk computed (pipeline.study.timing)

    def path(self, chunk: Chunk) -> Path:
        return self.directory / f"{chunk.name}{CHUNK_SUFFIX}"

    def run(self, chunks: list[Chunk]) -> pd.DataFrame:
        """The rows of ``chunks``, in their order (computing the missing ones)."""
        tables = list(self.tables(chunks))
        if not tables:
            return chunk_schema(self.model).empty_table().to_pandas()
        return pa.concat_tables(tables).to_pandas()

    def tables(self, chunks: list[Chunk]) -> Iterator[pa.Table]:
        """The checked rows of each of ``chunks`` in turn (their order), computing the
        chunks that have no intact file meanwhile: a chunk's rows are given as soon as
        it and every chunk before it are stored, so that the caller checks and writes
        them while the workers compute (that work, about 1 % of the workers' on the
        default study, used to follow the last chunk with the workers idle: 4.5 % of a
        two-worker sweep's wall time). Only one chunk's rows are held at a time. A file found
        damaged while the others are computed is left for after them (``_load``
        says so, removes and recomputes it)."""
        pending, partly = self._pending(chunks)
        waiting = {chunk.name for chunk in pending}
        given = 0
        streaming = True
        for done in self._computing(pending, partly):
            waiting.discard(done.name)
            while streaming and given < len(chunks) and chunks[given].name not in waiting:
                try:
                    table = self._check(chunks[given])
                except ChunkError:
                    streaming = False  # the rest after the computation (_load)
                    break
                given += 1
                yield table
        for chunk in chunks[given:]:
            yield self._load(chunk)

    def _pending(self, chunks: list[Chunk]) -> tuple[list[Chunk], set[str]]:
        """The chunks of ``chunks`` to compute (no intact cached file, not stored whole
        from other caches' rows, which this does) and the names of those some of whose
        points other caches hold."""
        pending = [chunk for chunk in chunks if not self._intact(chunk)]
        self._found_cached |= {chunk.name for chunk in chunks} - {chunk.name for chunk in pending}
        self.cached += len(chunks) - len(pending)
        self.cached_points += sum(chunk.points.size for chunk in chunks) - sum(chunk.points.size for chunk in pending)
        self.bar.update(sum(chunk.points.size for chunk in chunks) - sum(chunk.points.size for chunk in pending))
        partly: set[str] = set()
        if self.reuse is not None:
            pending = [chunk for chunk in pending if not self._reused_whole(chunk, partly)]
        return pending, partly

    def _reused_whole(self, chunk: Chunk, partly: set[str]) -> bool:
        """Store ``chunk`` from other caches' rows if they hold all its points (True);
        name it in ``partly`` if they hold some. Only one chunk's rows are held at a
        time: a partly reused chunk looks its rows up again when it is sent to be
        computed (``_jobs``)."""
        rows = self.reuse.rows(chunk.points)
        if rows is None:
            return False
        if rows.num_rows < chunk.points.size:
            partly.add(chunk.name)
            return False
        write_chunk(self.path(chunk), rows, ChunkClaim(chunk.name, self.key, chunk.points, self.rows_key))
        self.reused += 1
        self.reused_points += rows.num_rows
        self._stored(chunk, chunk.points.size)
        return True

    def _jobs(self, pending: list[Chunk], partly: set[str]) -> Iterator[tuple[Chunk, pa.Table | None]]:
        """Each chunk to compute with the rows other caches hold of its points (None:
        all are computed), looked up as it is sent to be computed."""
        for chunk in pending:
            rows = self.reuse.rows(chunk.points) if chunk.name in partly else None
            self._reused_rows[chunk.name] = 0 if rows is None else rows.num_rows
            self.reused_points += self._reused_rows[chunk.name]
            yield chunk, rows

    def _check(self, chunk: Chunk) -> pa.Table:
        table = read_chunk(self.path(chunk), ChunkClaim(chunk.name, self.key, chunk.points, self.rows_key))
        check_rows(table, self.model, chunk.points, grid_values(self.config, points=chunk.points))
        return table

    def _intact(self, chunk: Chunk) -> bool:
        path = self.path(chunk)
        if not os.path.lexists(path):
            return False
        try:
            self._check(chunk)
            return True
        except ChunkError as err:
            self._damaged(chunk, err)
            return False

    def _damaged(self, chunk: Chunk, err: ChunkError) -> None:
        print(
            f"pipeline sweep: cached chunk {self.path(chunk)} is damaged ({' '.join(str(err).split())}); "
            "recomputing it",
            file=sys.stderr,
        )
        remove(self.path(chunk))

    def _load(self, chunk: Chunk) -> pa.Table:
        """The checked rows of a chunk computed or found intact by ``tables``; if its
        file was damaged since, it is recomputed here (and said)."""
        try:
            return self._check(chunk)
        except ChunkError as err:
            self._damaged(chunk, err)
        if chunk.name in self._found_cached:  # counted as cached: it is computed now instead
            self._found_cached.discard(chunk.name)
            self.cached -= 1
            self.cached_points -= chunk.points.size
        for _ in self._computing([chunk]):  # damaged since it was stored: computed whole (and counted again)
            pass
        try:
            return self._check(chunk)
        except ChunkError as err:
            raise SweepIntegrityError(f"chunk {chunk.name} fails its check right after computing: {err}") from None

    def _computing(self, pending: list[Chunk], partly: set[str] | None = None) -> Iterator[Chunk]:
        """Compute ``pending`` (through the backend), giving each chunk once it is
        stored (in the order they finish); ``partly``: the names of those some of whose
        points other caches hold (only the rest are run)."""
        if not pending:
            return
        jobs = self._jobs(pending, partly or set())
        config = self.config
        n_jobs = workers(config, len(pending))
        local = config.run.backend != "dask"
        in_process = config.run.backend in ("sequential", "threads") or (n_jobs == 1 and local)
        # Compile (or load) the kernels here when this process runs them, or those not
        # compiled yet: worker processes then load the cache instead of all compiling
        # at once. Otherwise they load them themselves (0.4 s saved).
        load_kernels(config, needed_kernels(config) if in_process else missing_kernels(config))
        # Workers of a Dask scheduler are not this sweep's children (maybe not on this
        # machine): they live as their cluster says; every other worker watches us.
        pid = None if config.run.backend == "dask" and config.run.scheduler else os.getpid()
        keys = (self.key, pid)
        if config.run.backend == "sequential" or (n_jobs == 1 and local):
            yield from self._store(_compute(config, c, self.path(c), *keys, rows, self.rows_key) for c, rows in jobs)
            return
        with _backend(config, n_jobs) as settings:
            parallel = joblib.Parallel(return_as="generator_unordered", **settings)
            yield from self._store(
                parallel(
                    joblib.delayed(_compute)(config, c, self.path(c) if local else None, *keys, rows, self.rows_key)
                    for c, rows in jobs
                )
            )

    def _store(self, results) -> Iterator[Chunk]:
        """Store each result of ``results`` (a table that came back: a cluster's), count
        it and give its chunk."""
        for chunk, table, timing in results:
            self.timings.append(timing)
            if table is not None:
                write_chunk(self.path(chunk), table, ChunkClaim(chunk.name, self.key, chunk.points, self.rows_key))
            self.computed += 1
            self.computed_points += chunk.points.size - self._reused_rows.get(chunk.name, 0)
            self._stored(chunk, chunk.points.size)
            yield chunk

    def _stored(self, chunk: Chunk, points: int) -> None:
        self.bar.update(points)
        self.bar.set_postfix_str(f"chunks {self.computed + self.cached + self.reused}")
        if self.on_chunk is not None:
            self.on_chunk(chunk)


def _stop(tables: Iterator[pa.Table]) -> None:
    """Close the generator of a sweep's rows (``ChunkRunner.tables``), and with it the
    pool still computing chunks for it, when the loop over it ends early (an error
    while writing the rows, Ctrl-C): its workers would otherwise go on writing into
    a cache whose lock is released. joblib's warning about results not used is
    silenced (the caller reports the error in its own words)."""
    close = getattr(tables, "close", None)
    if close is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            close()


@contextmanager
def cache_lock(directory: Path, timeout: float | None = None) -> Iterator[None]:
    """Hold the lock of the chunk cache ``directory`` (its LOCK_NAME file): one run at
    a time. If another live run holds it, say so on stderr (one line) and wait for
    it, at most ``timeout`` seconds (None: as long as it takes) before CacheBusyError.
    The lock is the operating system's (flock), so a killed run never leaves it held.
    Under the lock, temporaries left by a killed run are removed."""
    from filelock import FileLock, Timeout

    lock = FileLock(directory / LOCK_NAME)
    try:
        try:
            lock.acquire(timeout=0)
        except Timeout:  # (a Timeout is an OSError too)
            wait = "" if timeout is None else f" for up to {timeout:g} s"
            print(
                f"pipeline sweep: another run is using the chunk cache {directory}; waiting{wait} until it "
                "finishes (Ctrl-C stops)",
                file=sys.stderr,
                flush=True,
            )
            lock.acquire(timeout=-1 if timeout is None else timeout)
    except Timeout:
        raise CacheBusyError(
            f"{directory}: another run still holds this chunk cache (lock {directory / LOCK_NAME}) after "
            f"{timeout:g} s; wait for it to finish, or use another output"
        ) from None
    except OSError as err:
        raise OutputPathError(f"{directory}: cannot lock this chunk cache ({err.strerror or err})") from None
    try:
        for stale in directory.glob(".*.tmp"):  # a killed run's unfinished chunk
            stale.unlink(missing_ok=True)
        yield
    finally:
        lock.release()


def run_sweep(
    config: SweepConfig,
    *,
    force: bool = False,
    progress: bool | None = None,
    on_chunk: Callable[[Chunk], None] | None = None,
    inputs: tuple = (),
    lock_timeout: float | None = None,
    frame: bool | None = None,
) -> SweepOutcome:
    """Run (or resume) the sweep of ``config`` and write its Parquet file atomically.

    ``force`` drops the cached chunks first (once no other run uses them).
    ``progress``: a tqdm bar on stderr (default: only when stderr is a terminal).
    ``on_chunk(chunk)`` is called after every chunk is stored (tests use it to
    interrupt a sweep). ``inputs``: files the output must not replace (the config
    file); the output path is checked first (``store.check_output``:
    OutputPathError, nothing computed), and run.n_jobs against the machine
    (ConfigError). ``lock_timeout``: seconds to wait for another run holding the
    same chunk cache (None: wait; then CacheBusyError). With ``refine.levels`` > 0
    the grid is refined adaptively (``pipeline.study.refine``). ``frame``: read the
    written file back for ``SweepOutcome.frame`` now (True), only when first asked for
    (False: a caller that never asks, such as the command line, saves the read: 1.0 s
    profiled for the 147,456 rows of the default study at 384 x 384, serial after the
    last chunk), or now up to EAGER_FRAME_POINTS points (None).

    The results are streamed chunk by chunk into the Parquet file (row groups), so
    memory does not grow with the grid; every row is checked to be its grid point's
    and every point to have exactly one row before the file is renamed into place.
    """
    from tqdm import tqdm

    from pipeline.study.refine import refined_frame

    began, clock_began = time.perf_counter(), time.monotonic()
    check_output(config.output, "results", force=force, inputs=inputs, study=config)  # before any work
    check_step_budget(config)  # ConfigError before any work: no run is unbounded
    workers(config, 1)  # refuses an n_jobs the machine cannot run, before any work
    directory = cache_directory(config)
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputPathError(f"{config.output}: cannot make its chunk cache {directory} ({err.strerror})") from None
    show = sys.stderr.isatty() if progress is None else progress
    model = config.model.resolve()
    with cache_lock(directory, lock_timeout):
        if force:
            for stale in directory.glob(f"*{CHUNK_SUFFIX}"):
                remove(stale)
        rows_key = point_key(config)
        write_index(directory, config, cache_key(config), rows_key, config_file=config_source(config, resolve=False))
        # --force recomputes: nothing is reused from other caches either
        reuse = None if force else PointReuse.find(config, directory.parent, rows_key)
        with tqdm(total=config.n_points, unit="run", disable=not show, file=sys.stderr, smoothing=0.1) as bar:
            runner = ChunkRunner(config, directory, bar, on_chunk, reuse)
            if config.refine.levels > 0:
                refined = refined_frame(config, runner)[list(columns_for(model))]
                tables: Iterator[pa.Table] = iter([to_table({n: refined[n].to_numpy() for n in refined}, model)])
            else:
                tables = runner.tables(grid_chunks(config.n_points, config.run.chunk_size))
            tally = Tally(config.n_points)
            schema = axis_columns(config, chunk_schema(model).empty_table()).schema  # + initial.along's amplitude
            try:
                source = config_source(config, resolve=False)
                with ResultsWriter(config.output, schema, config.to_dict(), source=source) as writer:
                    for table in tables:
                        tally.add(table)
                        writer.write(axis_columns(config, table))
                    tally.check()
                    path = writer.commit()
            finally:
                _stop(tables)
    # read now (the file may be replaced later), when it is small enough to hold
    eager = config.n_points <= EAGER_FRAME_POINTS if frame is None else frame
    rows = [read_frame(path)] if eager else []
    return SweepOutcome(
        path, time.perf_counter() - began, runner.computed, runner.cached, config.n_points, tally.counts(),
        tally.agreeing, runner.reused, runner.computed_points, runner.reused_points, runner.cached_points,
        tuple(runner.timings), (clock_began, time.monotonic()), rows, tally.status_counts(),
    )  # fmt: skip
