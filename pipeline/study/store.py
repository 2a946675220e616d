"""The results table: schema, Parquet writing (streamed, atomic) and checked reading.

One row per grid point. The schema follows the model (``columns_for(model)``): the
grid point, every parameter and initial value of the model, the variant, the label,
one amplitude per coordinate (amplitude_q1..amplitude_qN), the other features, the
step and the linear columns. Every column's unit and description are also written
into the Parquet field metadata (keys ``unit`` and ``description``). The file's
key-value metadata carries the resolved config as YAML (its ``model`` section names
the model: ``results_model(config)`` gives it back), the package version, the schema
version and provenance: ``engine`` (the engine "auto" resolved to, numba or numpy)
and ``computed_at`` (UTC, ISO 8601, when the table was written: metadata only, the
rows of a rerun are byte-identical), and, when the writer is told, ``source`` (the
sweep file it ran from: ``check_output`` lets only that file's sweeps replace it),
so a results file explains itself;
``pd.read_parquet(path)`` alone gives the tidy frame. ``ResultsWriter`` streams
tables into row groups (memory flat at any row count) and writes a SHA-256 of the
rows' values (``pipeline.study.integrity``: over the values, not the encoding) into
the footer metadata; ``read_results`` refuses anything that is not a complete
results table with one line (``ResultsError``): a feature outside its physical
range (``pipeline.study.ranges``), values that do not match their checksum (the
file was changed or damaged), and with ``grid=True`` a table whose rows are not its
stored config's grid (``check_grid``). Files of older schemas (4: no checksum; 5:
no ``cycle_status``) are refused: re-run their sweeps.

Temporaries: every output goes to ``.<name>.<8 random characters>.tmp`` beside it
and is renamed into place. A run killed while writing leaves that temporary; the
next write of the same output removes its stale ones (``remove_stale_temporaries``:
that exact pattern only, older than STALE_TEMPORARY_SECONDS and not locked by a
live writer), never any other file.
"""

from __future__ import annotations

import errno
import json
import os
import re
import tempfile
import time
from collections.abc import Mapping
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import yaml

from pipeline import __version__
from pipeline.classification.classify import LABELS
from pipeline.models import DEFAULT_MODEL, VARIANTS, Model
from pipeline.models.spec import state_unit
from pipeline.study.cycle_status import CYCLE_STATUS_MEANINGS, CYCLE_STATUSES
from pipeline.study.integrity import ALGORITHMS, DIGEST_KEY, DigestMismatch, TableDigest, check_digest, parse_record
from pipeline.study.ranges import RangeViolation, check_ranges

if TYPE_CHECKING:  # pandas is imported by pyarrow when a frame is made, not here:
    import pandas as pd  # sweep workers only write Arrow chunks and never pay for it

    from pipeline.study.config import SweepConfig

SCHEMA_VERSION = 6  # 2: decay_time; 3: the schema follows the model (any N), units in field metadata;
# 4: fit standard errors, late fit, start/peak amplitude, final speed, certified cycles, divergence;
# 5: the same columns, a checksum of the values in the footer (integrity.DIGEST_KEY);
# 6: cycle_status (the shooting's outcome: 'too_long' runs were not shot, too costly)
#: Schema versions read: the current one only. Files before 5 carry no checksum (an
#: older file would be trusted on its structure alone: a changed value or config
#: would pass), files of 5 no cycle_status; each is refused in one line saying to
#: re-run its sweep (OLDER_SCHEMA_ADVICE).
READABLE_SCHEMA_VERSIONS: tuple[int, ...] = (6,)
#: Why a file of an older schema is refused, and what to do.
OLDER_SCHEMA_ADVICE = (
    "files of 5 lack the cycle_status column, files before 5 a checksum of their values; re-run its sweep"
)
METADATA_KEY = b"pipeline"
LINEAR_LABELS: tuple[str, ...] = ("stable", "flutter", "neutral", "divergence")
MODEL_NAMES: tuple[str, ...] = VARIANTS  # the ``model`` column holds the variant

#: A column: (dtype, unit, description).
Column = tuple[str, str, str]


def columns_for(model: Model | None = None) -> dict[str, Column]:
    """Every column of ``model``'s results table (default: the default model), its
    dtype, unit and description, in table order (the README renders this)."""
    return dict(_columns_for(model))


def column_clashes(model: Model) -> list[str]:
    """The parameter and initial-value names of ``model`` that are also names of the
    results' own columns (a model of one's own may call a parameter ``period`` or
    ``dt``): each would silently replace that column, so a sweep refuses the model."""
    own = _results_own_columns(model)
    return [name for name in (*model.parameter_names, *model.initial_names) if name in own]


@cache
def _columns_for(model: Model | None) -> dict[str, Column]:
    if model is None:
        from pipeline.study.config import ModelChoice

        model = ModelChoice().resolve()
    columns: dict[str, Column] = {}
    for spec in model.parameters:
        columns[spec.name] = ("float64", spec.unit, f"model parameter: {spec.description}")
    for name in model.initial_names:
        state = name[:-2]
        what = "angle" if state.startswith("q") else "angular rate"
        columns[name] = ("float64", state_unit(state), f"initial value of {state} (link {state[1:]} {what})")
    own = dict(_results_own_columns(model))  # a copy: the cached table stays whole
    return {"point": own.pop("point"), **columns, **own}


@cache
def _results_own_columns(model: Model) -> dict[str, Column]:
    """The table's columns that are not the model's parameters and initial values
    (``point`` first, then the run's outcome and features), in table order."""
    coordinates = model.coordinate_names
    largest = f"max({', '.join(f'|{q}|' for q in coordinates)})" if len(coordinates) <= 2 else "max_i |q_i|"
    columns: dict[str, Column] = {"point": ("int64", "", "index of the grid point in grid order")}
    columns["model"] = ("category", "", f"variant of model {model.key.rsplit('-', 1)[0]}: cubic (third-order "
                        "truncation, the paper's eq. 13 for ziegler) or exact")  # fmt: skip
    columns["label"] = ("category", "", "simulated outcome: " + ", ".join(LABELS))
    for q in coordinates:
        columns[f"amplitude_{q}"] = ("float64", "rad", f"max |{q}| over the last 10 % of the run")
    columns.update(
        {
            "growth_rate": ("float64", "1/s", "envelope growth rate fitted over the settled part (NaN if too short)"),
            "growth_rate_stderr": (
                "float64",
                "1/s",
                "standard error of growth_rate from the fit's residuals (NaN with fewer than 3 groups)",
            ),
            "late_growth_rate": ("float64", "1/s", "the same fit over the last half of the settled groups"),
            "late_growth_rate_stderr": ("float64", "1/s", "standard error of late_growth_rate"),
            "period": ("float64", "s", "mean period of q1 from upward zero crossings (settled part)"),
            "escape_time": (
                "float64",
                "s",
                "time the run left the escape radius or went non-finite (NaN if never)",
            ),
            "decay_time": (
                "float64",
                "s",
                "time the run was stopped as decayed, its envelope below decay_ratio x its start (NaN if it ran on)",
            ),
            "start_amplitude": (
                "float64",
                "rad",
                f"{largest} at t = 0 (the first window's if q(0) = 0): what growth is measured from",
            ),
            "initial_amplitude": ("float64", "rad", f"{largest} in the first envelope window"),
            "settled_amplitude": ("float64", "rad", f"{largest} in the last envelope group"),
            "peak_amplitude": ("float64", "rad", f"largest {largest} of the run (before an escape)"),
            "envelope_spread": ("float64", "", "(max - min) / max of the settled envelope groups"),
            "envelope_groups": ("int64", "", "envelope groups the growth rate was fitted on"),
            "settled_duration": ("float64", "s", "time spanned by those groups"),
            "crossings": ("int64", "", "upward zero crossings of q1 in the settled part"),
            "turns": ("int64", "", "steps in which some velocity reversed (0: the run never turned back)"),
            "final_speed": ("float64", "rad/s", "max_i |v_i| at the end of the run"),
            "certified": (
                "bool",
                "",
                "True where shooting found a stable periodic orbit (Floquet multipliers "
                "inside the unit circle): a certified limit_cycle",
            ),
            "cycle_status": (
                "category",
                "",
                "outcome of the shooting for a periodic orbit (only a converged, stable orbit certifies a "
                "limit_cycle; the others leave the label as the run decided it) - "
                + "; ".join(f"{status}: {meaning}" for status, meaning in CYCLE_STATUS_MEANINGS.items()),
            ),
            "cycle_period": ("float64", "s", "period of the periodic orbit found by shooting (NaN if none)"),
            "cycle_amplitude": ("float64", "rad", "max_i |q_i| along that orbit"),
            "floquet_max": ("float64", "", "largest modulus of its nontrivial Floquet multipliers (< 1: stable)"),
            "t_end_used": (
                "float64",
                "s",
                "duration finally integrated (t_end, doubled while undecided up to t_max or "
                "solver.growth_times e-folding times)",
            ),
            "dt": ("float64", "s", "time step (halved where the step check changed the label)"),
            "step_checked": (
                "bool",
                "",
                "True where the run was repeated at half the step (it escaped, was an "
                "uncertified limit cycle, or came near the escape radius)",
            ),
            "linear_abscissa": ("float64", "1/s", "spectral abscissa of the linearisation at q = 0"),
            "linear_label": ("category", "", " / ".join(LINEAR_LABELS) + " from the eigenvalues"),
            "inferred": ("bool", "", "True where adaptive refinement filled the cell from agreeing corners"),
        }
    )
    return columns


def ranged_columns(model: Model) -> list[str]:
    """The columns of ``model``'s table whose values ``ranges.RULES`` bounds (each
    has a rule): all but the grid values (parameters and initial values: checked
    finite, and against the grid) and the categories and booleans (checked by type)."""
    grid = {*model.parameter_names, *model.initial_names}
    schema = columns_for(model).items()
    return [name for name, (dtype, _, _) in schema if dtype in ("float64", "int64") and name not in grid]


#: The columns of the default model (ziegler: two coordinates).
COLUMNS: dict[str, Column] = columns_for()

CATEGORIES: dict[str, tuple[str, ...]] = {
    "label": LABELS,
    "linear_label": LINEAR_LABELS,
    "model": MODEL_NAMES,
    "cycle_status": CYCLE_STATUSES,
}


def results_model(config: Mapping | None) -> Model:
    """The model a results file was computed with, from its config dict (the
    ``model`` section; the legacy ``solver.model`` as the variant; defaults as in
    ``pipeline.study.config``)."""
    from pipeline.study.config import ModelChoice

    config = config or {}
    section = config.get("model") or {}
    solver = config.get("solver") or {}
    variant = section.get("variant") or solver.get("model") or "cubic"
    return ModelChoice(section.get("name") or DEFAULT_MODEL, variant, section.get("n_links")).resolve()


def _field_metadata(column: Column) -> dict[bytes, bytes]:
    _, unit, description = column
    return {b"unit": unit.encode(), b"description": description.encode()}


def _typed_array(name: str, dtype: str, values) -> pa.Array:
    """One column as an Arrow array of its schema type (categories as dictionaries
    over the fixed category list, so that every chunk shares one dictionary)."""
    if dtype == "category":
        categories = CATEGORIES[name]
        code_of = {value: code for code, value in enumerate(categories)}
        values = np.asarray(values, dtype=object).tolist()
        codes = np.fromiter((code_of.get(value, -1) for value in values), dtype=np.int8, count=len(values))
        if np.any(codes < 0):
            unknown = sorted({str(value) for value in values if value not in code_of})
            raise ValueError(f"column {name} has {unknown}; allowed: {categories}")
        return pa.DictionaryArray.from_arrays(pa.array(codes, pa.int8()), pa.array(list(categories)))
    return pa.array(np.asarray(values).astype(dtype))


def to_table(columns: Mapping[str, np.ndarray], model: Model | None = None) -> pa.Table:
    """The typed results table of ``model`` (default: the default model) from column
    arrays (every key of ``columns_for(model)``), units in the field metadata."""
    schema = columns_for(model)
    missing = [name for name in schema if name not in columns]
    if missing:
        raise KeyError(f"results lack columns {missing}")
    arrays = [_typed_array(name, column[0], columns[name]) for name, column in schema.items()]
    fields = [
        pa.field(name, array.type, metadata=_field_metadata(column))
        for (name, column), array in zip(schema.items(), arrays, strict=True)
    ]
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


def frame_from_tables(tables: list[pa.Table], model: Model | None = None) -> pd.DataFrame:
    """One DataFrame from tables of the results schema, in order."""
    if not tables:
        return to_frame({name: [] for name in columns_for(model)}, model)
    return pa.concat_tables(tables).to_pandas()


def to_frame(columns: Mapping[str, np.ndarray], model: Model | None = None) -> pd.DataFrame:
    """The typed results DataFrame from column arrays (every key of ``columns_for(model)``)."""
    return to_table(columns, model).to_pandas()


#: Suffix of the temporaries ``atomic_path`` makes (``.<name>.<random>.tmp``).
TEMPORARY_SUFFIX = ".tmp"
#: A temporary younger than this (s) is never taken for stale: it may be a live
#: writer's between its creation and its lock.
STALE_TEMPORARY_SECONDS = 60.0
#: mkstemp's random part: 8 characters of [a-z0-9_].
_RANDOM_PART = r"[a-z0-9_]{8}"


class FolderNotWritable(OSError):
    """No file can be made in the folder of an output ``filename`` (read-only file
    system, no permission): the OSError of the temporary, naming the output and its
    folder instead of the temporary's random name. ``str()`` is one line,
    '<path>: cannot write in <folder> (<reason>)', as the up-front checks say it."""

    def __init__(self, errno: int | None, strerror: str | None, path: Path) -> None:
        super().__init__(errno, strerror or "cannot make a file there", str(path))
        self.folder = path.parent

    def __str__(self) -> str:
        return f"{self.filename}: cannot write in {self.folder} ({self.strerror})"


def atomic_path(path: Path) -> Path:
    """A temporary sibling of ``path`` (``.<name>.<random>.tmp``) that is renamed
    into place when complete; FolderNotWritable (an OSError naming ``path`` and its
    folder, not the temporary) when none can be made there."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        handle, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TEMPORARY_SUFFIX, dir=path.parent)
    except OSError as err:
        raise FolderNotWritable(err.errno, err.strerror, path) from None
    os.close(handle)
    # mkstemp makes the file owner-only; results are ordinary files (umask applies).
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(name, 0o666 & ~umask)
    return Path(name)


def lock_temporary(tmp: Path) -> int | None:
    """Hold an advisory lock (flock) on the temporary ``tmp`` while it is written, so
    that ``remove_stale_temporaries`` of another process leaves it alone; returns the
    descriptor to pass to ``unlock_temporary`` (None where flock does not exist). A
    killed writer's lock goes with it."""
    try:
        import fcntl
    except ImportError:  # not POSIX: the age rule alone protects a live writer
        return None
    fd = os.open(tmp, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)
    return fd


def unlock_temporary(fd: int | None) -> None:
    if fd is not None:
        os.close(fd)  # closing the descriptor releases its flock


def temporaries_of(path: Path) -> list[Path]:
    """The files beside ``path`` named as ``atomic_path`` names its temporaries."""
    pattern = re.compile(re.escape(f".{path.name}.") + _RANDOM_PART + re.escape(TEMPORARY_SUFFIX))
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return []
    return [Path(entry.path) for entry in entries if pattern.fullmatch(entry.name)]


def remove_stale_temporaries(path: Path, now: float | None = None) -> list[Path]:
    """Remove the temporaries a killed writer left beside ``path``: regular files
    (not links) named ``.<name>.<random>.tmp`` (``atomic_path``), untouched for
    STALE_TEMPORARY_SECONDS, whose flock nobody holds (``lock_temporary``). Any other
    file is never touched. Returns the paths removed; failures are skipped."""
    now = time.time() if now is None else now
    removed = []
    for tmp in temporaries_of(Path(path)):
        try:
            info = tmp.lstat()
            if not tmp.is_file() or tmp.is_symlink() or now - info.st_mtime < STALE_TEMPORARY_SECONDS:
                continue
            fd = os.open(tmp, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        except OSError:
            continue
        try:
            try:
                import fcntl

                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except ImportError:
                pass
            except OSError:  # a live writer holds it
                continue
            tmp.unlink()
            removed.append(tmp)
        except OSError:
            continue
        finally:
            os.close(fd)
    return removed


def write_atomic_bytes(path: Path, data: bytes, *, clean_stale: bool = False) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename. With
    ``clean_stale``, first remove the stale temporaries of ``path`` that a killed
    writer left (``remove_stale_temporaries``; off by default: a chunk writer of a
    large cache would list its folder for every chunk)."""
    if clean_stale:
        remove_stale_temporaries(path)
    tmp = atomic_path(path)
    fd = lock_temporary(tmp)
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        unlock_temporary(fd)
        tmp.unlink(missing_ok=True)


def results_schema(schema: pa.Schema, config: Mapping, source: str | os.PathLike | None = None) -> pa.Schema:
    """``schema`` (Arrow) as a results file stores it: each column of the config's
    model with its unit and description in the field metadata, and the pipeline
    metadata (config as YAML, package and schema version; with ``source``, the sweep
    file it ran from as SOURCE_KEY, as given) in the file metadata."""
    from pipeline.study.config import dump_yaml  # config imports nothing of this module

    known = columns_for(results_model(config))
    fields = [f.with_metadata(_field_metadata(known[f.name])) if f.name in known else f for f in schema]
    meta = dict(schema.metadata or {})
    meta[METADATA_KEY] = json.dumps(
        {
            "schema_version": SCHEMA_VERSION,
            "package_version": __version__,
            **provenance(config),
            **({SOURCE_KEY: str(source)} if source is not None else {}),
            "config": dump_yaml(dict(config)),
        }
    ).encode()
    return pa.schema(fields, metadata=meta)


#: The environment variable (reproducible-builds.org) that pins ``computed_at``: seconds since the epoch.
SOURCE_DATE_EPOCH = "SOURCE_DATE_EPOCH"
#: Largest SOURCE_DATE_EPOCH: 9999-12-31T23:59:59Z, the last second a datetime holds.
MAX_SOURCE_DATE_EPOCH = 253_402_300_799
SOURCE_DATE_EPOCH_ALLOWED = (
    f"unset, or a whole number of seconds since 1970-01-01 UTC from 0 to {MAX_SOURCE_DATE_EPOCH} "
    "(digits only, as `date +%s` prints)"
)


class SourceDateEpochError(ValueError):
    """SOURCE_DATE_EPOCH is set to something else than SOURCE_DATE_EPOCH_ALLOWED;
    ``str()`` is one line. (numpy.f2py, imported by scipy, reads it with int() too
    and fails with a traceback, so the command line checks it first.)"""


def pinned_epoch(environ: Mapping[str, str] | None = None) -> int | None:
    """SOURCE_DATE_EPOCH of ``environ`` (default os.environ) in seconds, None when
    unset; anything but SOURCE_DATE_EPOCH_ALLOWED (empty, 'abc', '1e10', '-1')
    raises SourceDateEpochError."""
    raw = (os.environ if environ is None else environ).get(SOURCE_DATE_EPOCH)
    if raw is None:
        return None
    text = raw.strip()
    # length first: int() of thousands of digits is refused (or slow) on its own
    if not (text.isascii() and text.isdigit()) or len(text) > 12 or int(text) > MAX_SOURCE_DATE_EPOCH:
        shown = repr(raw if len(raw) <= 40 else raw[:40] + "...")
        raise SourceDateEpochError(
            f"environment: {SOURCE_DATE_EPOCH}={shown}: not a time in seconds; allowed: {SOURCE_DATE_EPOCH_ALLOWED}"
        )
    return int(text)


def provenance(config: Mapping, now: float | None = None) -> dict[str, str]:
    """How a table was computed, for its metadata: ``engine``, the engine the
    config's ``solver.engine`` resolves to in this process ("auto" -> numba when it
    can be imported, else numpy; chunk caches are keyed by the same resolution, so
    cached rows came from it too), and ``computed_at``, the UTC time the table is
    written (ISO 8601, seconds; SOURCE_DATE_EPOCH, the reproducible-builds variable,
    fixes it, so that a rerun gives the same file bytes, e.g. for DVC hashes).
    Metadata only: the rows do not depend on either."""
    from datetime import UTC, datetime

    from pipeline.engines.registry import resolve_engine

    solver = config.get("solver") if isinstance(config, Mapping) else None
    asked = solver.get("engine", "auto") if isinstance(solver, Mapping) else "auto"
    try:
        engine = resolve_engine(str(asked))
    except (ValueError, RuntimeError):
        engine = str(asked)
    if now is None:
        pinned = pinned_epoch()
        now = float(pinned) if pinned is not None else time.time()
    stamp = datetime.fromtimestamp(now, UTC)
    return {"engine": engine, "computed_at": stamp.isoformat(timespec="seconds").replace("+00:00", "Z")}


def chunk_schema(model: Model | None = None) -> pa.Schema:
    """The Arrow schema of ``model``'s rows as ``to_table`` makes them."""
    return to_table({name: [] for name in columns_for(model)}, model).schema


#: Rows per Parquet row group of a results file: few enough groups that the footer
#: stays small at 2e7 rows, small enough that a group in memory is tens of MB.
ROW_GROUP_ROWS = 131_072


class ResultsWriter:
    """Streams tables into a results Parquet file: rows are gathered into row groups
    of ROW_GROUP_ROWS and written to a temporary sibling of ``path``, renamed into
    place by ``commit()``, so memory stays flat whatever the row count and a reader
    never sees a partial file. Leaving the context without ``commit()`` (an error)
    removes the temporary and leaves ``path`` as it was.

    ``schema``: the Arrow schema of the tables (``chunk_schema(model)`` for a sweep);
    ``config``: the plain config dict stored in the metadata; ``source``: the sweep
    file it ran from (``config_source``), recorded for ``check_output``."""

    def __init__(
        self, path: str | os.PathLike, schema: pa.Schema, config: Mapping, source: str | os.PathLike | None = None
    ) -> None:
        self.path = Path(path)
        if source is not None:
            source = source_record(source, self.path)
        self.schema = results_schema(schema, config, source)
        self.rows = 0
        self._pending: list[pa.Table] = []
        self._pending_rows = 0
        self._digest = TableDigest(self.schema)
        remove_stale_temporaries(self.path)  # what a killed run of this output left
        self._tmp = atomic_path(self.path)
        self._lock = lock_temporary(self._tmp)
        try:
            self._writer: pq.ParquetWriter | None = pq.ParquetWriter(str(self._tmp), self.schema)
        except BaseException:
            unlock_temporary(self._lock)
            self._tmp.unlink(missing_ok=True)
            raise

    def write(self, table: pa.Table) -> None:
        """Append the rows of ``table`` (of the writer's schema, metadata aside)."""
        if not table.schema.equals(self.schema, check_metadata=False):
            raise ValueError(f"{self.path}: a table of another schema cannot be appended")
        table = table.cast(self.schema)
        self._digest.update(table)
        self._pending.append(table)
        self._pending_rows += table.num_rows
        self.rows += table.num_rows
        if self._pending_rows >= ROW_GROUP_ROWS:
            self._flush(whole_groups=True)

    def _flush(self, whole_groups: bool = False) -> None:
        """Write the pending rows (only whole row groups, keeping the rest, when asked)."""
        if not self._pending or self._writer is None:
            return
        rows = pa.concat_tables(self._pending)
        size = rows.num_rows - rows.num_rows % ROW_GROUP_ROWS if whole_groups else rows.num_rows
        if size:
            self._writer.write_table(rows.slice(0, size), row_group_size=ROW_GROUP_ROWS)
        rest = rows.slice(size)
        self._pending, self._pending_rows = ([rest] if rest.num_rows else []), rest.num_rows

    def commit(self) -> Path:
        """Write what is left, close the file and rename it into place."""
        if self._writer is None:
            raise ValueError(f"{self.path}: already committed or aborted")
        self._flush()
        self._writer.add_key_value_metadata({DIGEST_KEY: self._digest.record(self.schema.metadata[METADATA_KEY])})
        self._writer.close()
        self._writer = None
        os.replace(self._tmp, self.path)
        unlock_temporary(self._lock)
        self._lock = None
        return self.path

    def abort(self) -> None:
        if self._writer is not None:
            try:
                self._writer.close()
            finally:
                self._writer = None
        self._pending = []
        unlock_temporary(self._lock)
        self._lock = None
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> ResultsWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.abort()  # after commit() this only removes nothing


def write_results(frame: pd.DataFrame, path: str | os.PathLike, config: dict) -> Path:
    """Write ``frame`` to Parquet at ``path`` atomically, with the config (a plain
    dict, stored as YAML), package version and schema version in the metadata and
    each known column's unit and description in its field metadata."""
    table = pa.Table.from_pandas(frame, preserve_index=False)
    with ResultsWriter(path, table.schema, config) as writer:
        writer.write(table)
        return writer.commit()


def read_frame(path: str | os.PathLike) -> pd.DataFrame:
    """The rows of a results file written by this module, as a DataFrame, checked
    against their checksum only (for files this process has just written, which may
    have been changed since; ``read_results`` checks a file fully)."""
    try:
        parquet = pq.ParquetFile(path)
        table = parquet.read()
    except _READ_ERRORS as err:
        raise ResultsError(f"{path}: not a readable Parquet file ({_one_line(err)})") from None
    verify_digest(path, table, parquet.metadata.metadata or {})
    return table.to_pandas()


class ResultsError(ValueError):
    """A file that is not a readable results table of this pipeline; ``str()`` is one
    line naming the file and what is wrong with it."""


def _one_line(error: BaseException) -> str:
    return " ".join(f"{type(error).__name__}: {error}".split())[:200]


#: Largest pipeline metadata read from a results file (bytes): the config's YAML of
#: a real sweep is a few kB (list axes of 1e5 values about 2 MB).
MAX_METADATA_BYTES = 16 * 2**20

#: What reading a damaged Parquet file or its metadata can raise (pyarrow's errors,
#: decoding, a thrift footer of the wrong shape).
_READ_ERRORS = (OSError, pa.ArrowException, ValueError, TypeError, KeyError, IndexError, EOFError)


def _load_yaml(text: str):
    """YAML through the config loader's bounded SafeLoader (an alias bomb or deep
    nesting in a hostile file is refused before it is expanded)."""
    from pipeline.study import config as config_module

    loader = getattr(config_module, "_StrictLoader", yaml.SafeLoader)
    return yaml.load(text, Loader=loader)  # noqa: S506 (SafeLoader or a subclass)


def missing_reason(path: str | os.PathLike) -> str:
    """Why nothing is read at ``path``, which does not exist as a file: "no such file",
    or what a symbolic link there is instead (a loop, or a link to a missing target)."""
    target = Path(path)
    if not os.path.lexists(target):
        return "no such file"
    try:
        target.resolve(strict=True)
    except RuntimeError:  # Python < 3.13: a loop
        return "a symbolic link loop (it never reaches a file)"
    except OSError as err:
        if err.errno == errno.ELOOP:
            return "a symbolic link loop (it never reaches a file)"
        try:
            return f"a symbolic link to {os.readlink(target)}, which does not exist"
        except OSError:
            return "a symbolic link whose target does not exist"
    return "not a regular file"


def _checked_file(path: str | os.PathLike) -> Path:
    target = Path(path)
    if target.is_dir():
        raise ResultsError(f"{path}: is a directory, not a results file")
    if not target.is_file():
        reason = "no such results file" if not os.path.lexists(target) else missing_reason(target)
        raise ResultsError(f"{path}: {reason}" if not target.exists() else f"{path}: not a regular file")
    if target.stat().st_size == 0:
        raise ResultsError(f"{path}: empty file, not a results table")
    return target


def footer_metadata(path: str | os.PathLike) -> dict[bytes, bytes]:
    """The key-value metadata of the Parquet footer of ``path`` (the pipeline
    metadata and the checksum record); ResultsError (one line) for a file that is
    none or not Parquet."""
    target = _checked_file(path)
    try:
        return pq.read_metadata(target).metadata or {}
    except _READ_ERRORS as err:
        raise ResultsError(f"{path}: not a readable Parquet file ({_one_line(err)})") from None


def read_metadata(path: str | os.PathLike) -> dict:
    """The pipeline metadata of a results file: schema_version, package_version and
    config (parsed back into a dict). Raises ResultsError for anything else.

    The config's ``model.module`` is dropped: a file never chooses code to import (a
    forged one could name any module). A results file of a model stated in a user's
    module is read once that module is imported (registered) in the reading process;
    otherwise its config names no known model (one line)."""
    return _parse_metadata(path, footer_metadata(path))


def _parse_metadata(path: str | os.PathLike, meta: Mapping[bytes, bytes]) -> dict:
    if METADATA_KEY not in meta:
        raise ResultsError(f"{path}: not a pipeline results file (no '{METADATA_KEY.decode()}' metadata)")
    if len(meta[METADATA_KEY]) > MAX_METADATA_BYTES:
        raise ResultsError(f"{path}: pipeline metadata larger than {MAX_METADATA_BYTES // 2**20} MiB")
    try:
        info = json.loads(meta[METADATA_KEY])
        if not isinstance(info, dict) or not isinstance(info.get("config"), str):
            raise TypeError("not a mapping with a config text")
        info["config"] = _load_yaml(info["config"])
        if not isinstance(info["config"], dict) or type(info.get("schema_version")) is not int:
            raise TypeError("config or schema_version of the wrong type")
        if isinstance(info["config"].get("model"), dict):
            info["config"]["model"] = {k: v for k, v in info["config"]["model"].items() if k != "module"}
    except (ValueError, TypeError, KeyError, yaml.YAMLError, RecursionError) as err:
        raise ResultsError(
            f"{path}: damaged pipeline metadata ({_one_line(err)}); a trajectory file of "
            "`simulate` is not a results table"
        ) from None
    return info


#: pandas dtype kind each schema dtype must read back as ("category": categorical).
_KINDS = {"float64": "f", "int64": "i", "bool": "b"}


def _check_frame(path: str | os.PathLike, frame: pd.DataFrame, model: Model) -> None:
    """The rows of a results file make a results table of ``model``: its columns
    and their types, every feature in its physical range (``ranges.RULES``), at
    least one row, each grid point once, finite grid values (every parameter and
    initial value) and labels from the known categories."""
    import pandas as pd

    schema = columns_for(model)
    missing = [name for name in schema if name not in frame.columns]
    if missing:
        raise ResultsError(f"{path}: lacks the columns {missing} of model {model.key}")
    for name, (dtype, _, _) in schema.items():
        kind = frame[name].dtype
        if dtype == "category":
            if not isinstance(kind, pd.CategoricalDtype):
                raise ResultsError(f"{path}: column {name} is {kind}, expected categorical")
            unknown = set(map(str, kind.categories)) - set(CATEGORIES[name])
            if unknown:
                raise ResultsError(f"{path}: column {name} has {sorted(unknown)[:5]}; allowed: {CATEGORIES[name]}")
            missing_codes = int(frame[name].isna().sum())
            if missing_codes:
                raise ResultsError(
                    f"{path}: column {name} is missing (null) in {missing_codes} of {len(frame)} rows; "
                    f"allowed: {', '.join(CATEGORIES[name])}"
                )
        elif getattr(kind, "kind", None) != _KINDS[dtype]:
            raise ResultsError(f"{path}: column {name} is {kind}, expected {dtype}")
    try:
        check_ranges(lambda name: frame[name].to_numpy(), ranged_columns(model))
    except RangeViolation as err:
        raise ResultsError(f"{path}: {err}") from None
    if frame.empty:
        raise ResultsError(f"{path}: holds no rows")
    if frame["point"].duplicated().any():
        raise ResultsError(f"{path}: grid points repeat ({int(frame['point'].duplicated().sum())} duplicate rows)")
    for name in (*model.parameter_names, *model.initial_names):
        bad = int((~np.isfinite(frame[name].to_numpy())).sum())
        if bad:
            which = "every row" if bad == len(frame) else f"{bad} of {len(frame)} rows"
            raise ResultsError(f"{path}: column {name} is NaN or infinite in {which}; grid values are finite")


def is_basins_table(info: Mapping) -> bool:
    """Whether the pipeline metadata ``info`` (``read_metadata``) is a basins table's
    (``pipeline.study.basins.write_basins``: its ``kind`` entry)."""
    from pipeline.study.basins import BASINS_KIND

    return info.get("kind") == BASINS_KIND


def read_results(path: str | os.PathLike, *, grid: bool = False) -> tuple[pd.DataFrame, dict]:
    """The results DataFrame and the config dict it was computed from
    (``results_model(config)`` gives the model). Raises ResultsError (one line) for
    a file that is not a complete results table of this pipeline: not a file,
    empty, not Parquet or damaged, without or with damaged pipeline metadata, a
    basins table (``pipeline.study.basins_file`` reads those), of another schema
    version, lacking a column of its model or of the wrong type, a feature outside
    its range (``ranges.RULES``), no rows, repeated grid points, NaN or infinite grid
    values, unknown or missing labels, values that are not those its checksum was
    made of, a config (metadata) other than the one it was made with, or no checksum
    (``verify_digest``). With ``grid`` also one
    whose rows are not its stored config's grid (``check_grid``); ``info``,
    ``export`` and ``plot`` read with it."""
    footer = footer_metadata(path)
    info = _parse_metadata(path, footer)
    if is_basins_table(info):
        raise ResultsError(
            f"{path}: a basins table (written by `pipeline basins`), not a sweep's results table; "
            "`pipeline info`, `plot` and `export` read it, in Python pipeline.study.basins_file.read_basins_table"
        )
    if info["schema_version"] not in READABLE_SCHEMA_VERSIONS:
        version = str(info["schema_version"])[:20]
        readable = " and ".join(map(str, READABLE_SCHEMA_VERSIONS))
        newer = isinstance(info["schema_version"], int) and info["schema_version"] > SCHEMA_VERSION
        advice = (
            "written by a newer pipeline: read it with that version (a rerun here would replace it)"
            if newer
            else OLDER_SCHEMA_ADVICE
        )
        raise ResultsError(f"{path}: schema version {version}, this pipeline reads {readable} ({advice})")
    try:
        model = results_model(info["config"])
    except (TypeError, ValueError, AttributeError, KeyError) as err:
        raise ResultsError(f"{path}: its config names no known model ({_one_line(err)})") from None
    try:
        table = pq.read_table(path)
        frame = table.to_pandas()
    except _READ_ERRORS as err:
        raise ResultsError(f"{path}: not a readable Parquet file ({_one_line(err)})") from None
    _check_frame(path, frame, model)
    if grid:
        from pipeline.study.config import ConfigError, config_from_dict

        try:
            config = config_from_dict(info["config"], source=str(path))
        except ConfigError as err:
            raise ResultsError(
                f"{path}: its stored config is not a valid sweep config ({err.key}: {err.problem})"
            ) from None
        check_grid(path, frame, config)
    verify_digest(path, table, footer)
    return frame, info["config"]


#: What a refusal of a file whose values are not those written tells the user to do.
DAMAGED_ADVICE = "the file was changed or damaged since it was written; re-run the sweep, or remove it"


def verify_digest(path: str | os.PathLike, table: pa.Table, footer: Mapping[bytes, bytes]) -> None:
    """The rows ``table`` read from ``path`` and its pipeline metadata are those the
    checksum in its footer metadata ``footer`` (``footer_metadata``) was made of
    (``integrity``); ResultsError (one line) otherwise, and for a file without one.
    ``read_results`` checks it after the other checks: a forged table says what is
    wrong with it first, a damaged one that it was changed or damaged."""
    record = footer.get(DIGEST_KEY)
    if record is None:
        raise ResultsError(f"{path}: no checksum of its values (files of its version carry one); {DAMAGED_ADVICE}")
    try:
        check_digest(table, record, footer.get(METADATA_KEY))
    except DigestMismatch as err:
        raise ResultsError(f"{path}: {err}; {DAMAGED_ADVICE}") from None


#: Relative and absolute tolerance of a stored grid value against the config's (the
#: values are the same floats when the table was written by this code; older rounding
#: of range axes differed in the last digits).
GRID_RTOL, GRID_ATOL = 1e-9, 1e-12


def check_grid(path: str | os.PathLike, frame: pd.DataFrame, config) -> None:
    """The rows of ``frame`` (a table read from ``path``) are the grid of ``config``
    (a SweepConfig): one row per grid point, every point index on the grid, each
    row's axis values and fixed values those of its point (GRID_RTOL / GRID_ATOL),
    the ``model`` column the config's variant. Raises ResultsError (one line: the
    file, what is wrong and the first row where it is)."""
    from pipeline.study.grid import grid_values

    where = f"its stored config's grid ({' x '.join(f'{a.name} {a.num}' for a in config.axes)})"
    if len(frame) != config.n_points:
        raise ResultsError(
            f"{path}: {len(frame)} rows, but {where} has {config.n_points} points; the table does not match "
            "its config (a sweep writes one row per grid point)"
        )
    point = frame["point"].to_numpy()
    outside = np.flatnonzero((point < 0) | (point >= config.n_points))
    if outside.size:
        raise ResultsError(
            f"{path}: row {outside[0]} has point {point[outside[0]]}, outside {where} of points "
            f"0..{config.n_points - 1}"
        )
    expected = grid_values(config, points=point)
    for name in (n for n in expected if n != "point"):  # axes, fixed values, initial.along's starts
        if name not in frame:
            raise ResultsError(f"{path}: no column {name!r}, which {where} sets (the table does not match its config)")
        stored = frame[name].to_numpy(dtype=np.float64)
        bad = np.flatnonzero(~np.isclose(stored, expected[name], rtol=GRID_RTOL, atol=GRID_ATOL))
        if bad.size:
            row = bad[0]
            kind = "grid axis" if name in {a.name for a in config.axes} else "fixed or derived value"
            raise ResultsError(
                f"{path}: row {row} (point {point[row]}) has {name} = {float(stored[row])!r}, but {where} has "
                f"{name} = {float(expected[name][row])!r} there ({kind}; {bad.size} rows differ)"
            )
    variant = config.model.variant
    models = frame["model"].astype(str).to_numpy()
    bad = np.flatnonzero(models != variant)
    if bad.size:
        raise ResultsError(
            f"{path}: row {bad[0]} has model {models[bad[0]]!r}, but its stored config's variant is {variant!r}"
        )


class OutputPathError(ValueError):
    """An output path that must not be written; ``str()`` is one line."""


def _is_results_file(path: Path) -> bool:
    try:
        read_metadata(path)
        return True
    except ResultsError:
        return False


def _is_json_file(path: Path) -> bool:
    try:
        json.loads(path.read_text())
        return True
    except (OSError, ValueError):
        return False


#: What may be replaced at an output path without --force, by kind of output.
REPLACEABLE = {"results": (".parquet", _is_results_file), "metrics": (".json", _is_json_file)}


#: Name prefix of the empty file _check_writable makes and removes at once.
WRITE_PROBE_PREFIX = ".pipeline-write-probe-"


def _check_writable(path: str | os.PathLike, folder: Path) -> None:
    """``folder`` (resolved) can be made and written: its nearest existing ancestor is
    a directory that a file can be made in (tried: an empty file is made and removed).
    Refused with OutputPathError naming ``path``."""
    ancestor = folder
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputPathError(f"{path}: its folder {ancestor} is a file")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputPathError(f"{path}: cannot write in {ancestor}")
    # access() says yes to root everywhere, /proc and /sys too: make (and remove) a file there
    try:
        fd, probe = tempfile.mkstemp(prefix=WRITE_PROBE_PREFIX, dir=ancestor)
    except OSError as err:
        raise OutputPathError(f"{path}: cannot write in {ancestor} ({err.strerror or err})") from None
    os.close(fd)
    os.unlink(probe)


def check_folder(path: str | os.PathLike) -> Path:
    """Check an output folder before any work; returns it resolved. Refused
    (OutputPathError, one line): an existing file, an ancestor that is a file, or a
    place that cannot be written."""
    target = Path(path).expanduser().resolve()
    if target.exists() and not target.is_dir():
        raise OutputPathError(f"{path}: is a file; give a folder")
    _check_writable(path, target)
    return target


def check_output(
    path: str | os.PathLike,
    kind: str,
    *,
    force: bool = False,
    inputs: tuple = (),
    study: SweepConfig | str | None = None,
) -> Path:
    """Check an output path before any work is done; returns it resolved.

    Refused (OutputPathError, one line): a directory; a parent that is a file or
    cannot be created or written; one of the command's ``inputs``; a name without
    the kind's suffix (.parquet for results, .json for metrics); and, unless
    ``force``, an existing file that is not an earlier output of the same kind (a
    results table, a JSON file), so that no other file is ever overwritten, nor (with
    ``study``, the SweepConfig about to be written) a results file of another study
    (``other_study``): a config copied with its ``study:`` and ``output:`` lines
    unchanged would otherwise replace the study it came from. A rerun of the same
    sweep file (edited or not, any --set) replaces its own file. ``study`` may also
    be a study name alone (then only the names are compared).
    """
    suffix, same_kind = REPLACEABLE[kind]
    target = Path(path).expanduser().resolve()
    if target.suffix != suffix:
        raise OutputPathError(f"{path}: a {kind} file must end in {suffix}")
    if target.is_dir():
        raise OutputPathError(f"{path}: is a directory; give a file name ending in {suffix}")
    if any(target == Path(other).expanduser().resolve() for other in inputs):
        raise OutputPathError(f"{path}: is an input of this command; choose another output")
    _check_writable(path, target.parent)
    if target.exists() and not force and not same_kind(target):
        raise OutputPathError(
            f"{path}: exists and is not an earlier {kind} file of this pipeline; not replaced (--force replaces it)"
        )
    if study is not None and kind == "results" and target.exists() and not force:
        problem = other_study(Path(os.path.abspath(Path(path).expanduser())), study)
        if problem is not None:
            raise OutputPathError(f"{path}: {problem}; not replaced (choose another output, or --force replaces it)")
    return target


def config_source(config: SweepConfig, resolve: bool = True) -> Path | None:
    """The sweep file a SweepConfig was loaded from, None when it was not loaded from
    a file that is still there (``pipeline.sweep(dict)``, the command line): resolved,
    or (``resolve`` False) as the config names it, which is what a results file
    records relative to its own folder and a chunk cache's index names (lexical paths:
    a folder reached through a link keeps its records)."""
    source = getattr(config, "source", None)
    if source is None:
        return None
    try:
        path = Path(source).expanduser()
        if not path.is_file():
            return None
        return path.resolve() if resolve else path
    except (OSError, TypeError, ValueError, RuntimeError):
        return None


def other_study(path: Path, study: SweepConfig | str) -> str | None:
    """Why the results file at ``path`` is not an earlier output of the sweep
    ``study`` (a SweepConfig, or a study name), or None when it is one (or cannot be
    read: then the other checks decide).

    Same sweep: when both sources are known, the stored results' sweep file
    (``stored_sources``) resolves to this sweep's config file (its bytes may have
    changed: an edited config replaces its results; a project moved as a whole keeps
    the relative record); otherwise (a sweep not from a file, or results whose source
    is not recorded) the study name matches. Either way the model must match too: the
    same file run with ``--model chain --n-links 3`` is another study, whose rows
    would silently replace the two-bar table (and leave its charts stale)."""
    try:
        meta = footer_metadata(path)
        info = _parse_metadata(path, meta)
    except ResultsError:
        return None
    forged = _metadata_mismatch(meta)
    if forged is not None:
        return forged
    stored = info["config"]
    name = stored.get("study") if isinstance(stored.get("study"), str) else None
    if isinstance(study, str):
        if name is not None and name != study:
            return f"holds the results of study {name!r}, not of this study {study!r}"
        return None
    source = config_source(study)
    if source is not None:
        sources = stored_sources(path, info)
        if sources:
            if source not in sources:
                shown = ", ".join(str(other) for other in sorted(sources))
                return f"holds the results of study {name!r} from {shown}, not of this sweep file {source}"
            return _other_model(stored, study, name)
    new_name = getattr(study, "study", None)
    if name is not None and name != new_name:
        return f"holds the results of study {name!r}, not of this study {new_name!r}"
    return _other_model(stored, study, name)


def _metadata_mismatch(meta: Mapping[bytes, bytes]) -> str | None:
    """Why a file's pipeline metadata (which names its study and sweep file) is not
    the one its checksum record states, or None when it is, or when the file has no
    record (older schemas: then their own checks decide). The values are not read:
    this is what a file's owner is decided on, not whether its rows are sound."""
    record = meta.get(DIGEST_KEY)
    if record is None:
        return None
    try:
        algorithm, _, _, digest = parse_record(record)
    except DigestMismatch as err:
        return str(err)
    if ALGORITHMS[algorithm](meta.get(METADATA_KEY, b"")).hexdigest() != digest:
        return "its metadata (study, sweep file, config) does not match its checksum (changed or damaged)"
    return None


def _other_model(stored: Mapping, study: SweepConfig, name: str | None) -> str | None:
    """Why the stored config's model is not ``study``'s (None when it is)."""
    try:
        old_model = results_model(stored).key
    except (TypeError, ValueError, AttributeError, KeyError):
        old_model = None
    new_model = study.model.resolve().key
    if old_model != new_model:
        return f"holds the results of study {name!r} of model {old_model}, not of this study's model {new_model}"
    return None


#: The key of the pipeline metadata naming the sweep file a results table was
#: computed from (relative to the results file's folder; absent for a sweep not from
#: a file: then the study name and model decide, ``other_study``).
SOURCE_KEY = "source"


def stored_sources(path: Path, info: Mapping | None = None) -> set[Path]:
    """The sweep file (resolved, existing or not) the results file at ``path`` was
    computed from, as its metadata's SOURCE_KEY records it (relative to the file's
    folder, so that a project moved or cloned elsewhere keeps it); empty when not
    recorded (a sweep not from a file, or a file of an older writer)."""
    info = read_metadata(path) if info is None else info
    recorded = info.get(SOURCE_KEY)
    if not isinstance(recorded, str) or not recorded:
        return set()
    return {Path(os.path.normpath(_folder_of(path) / recorded)).resolve()}


def source_record(source: str | os.PathLike, path: str | os.PathLike) -> str:
    """SOURCE_KEY's value for a results file at ``path`` computed from the sweep file
    ``source``: its path relative to the results' folder (``_folder_of``), so that a
    project moved or cloned as a whole keeps the record."""
    return os.path.relpath(Path(source).resolve(), _folder_of(path))


def _folder_of(path: str | os.PathLike) -> Path:
    """The folder a file at ``path`` is in, as its path names it (absolute, symbolic
    links kept): the sweep file is recorded relative to it, and a '..' in that record
    is taken lexically (``os.path.normpath``), so a results file reached through a
    linked folder, or itself a link, keeps its record."""
    return Path(os.path.abspath(Path(path).expanduser())).parent
