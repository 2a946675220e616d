"""Reuse of cached rows across grids, point by point (a finer grid reruns only its new points).

A row's numbers depend on the model (variant, links, generated code), the solver
(engine, t_end, t_max, dt or the auto-dt rule, escape radius, max_steps,
growth_times, certify), the classifier thresholds and the numeric code, which the
sweep's *point key* (``sweep.point_key``) hashes, and on the point's own parameter
and initial values, which the row holds. Nothing else: not the grid the point
belongs to, nor (see below) the other points of its batch. So a row of another
study's cache may stand for a point of this grid when the point keys are equal and
every parameter and initial value of the row is bit-identical to the point's.

Nothing batch-level remains: runs shorter than ENVELOPE_WINDOWS steps record one
window per step, and ``simulate._run_once`` runs each window count as a group of
its own (it once took the fewest steps of the batch for all).

Finding donors is cheap: every cache directory holds a small index
(``INDEX_NAME``, in the chunk file format, checksummed) with its cache key, its
point key and its grid (axes and fixed values). Only caches of the same point key
are considered; a grid point's place in a donor grid follows from the index, and
only the donor chunk files whose point range holds a wanted point are read. A donor
chunk goes through the checks of every cached chunk (``chunks.read_rows``,
``chunks.check_rows`` against the donor's grid); a damaged one is said on stderr
(one line) and skipped, never used, never removed (it is another study's). Chunk
files are renamed into place complete, so a donor that another sweep is writing is
read without its lock: a chunk is either there whole or not at all.
"""

from __future__ import annotations

import math
import os
import re
import sys
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from pipeline.study.chunks import (
    CHUNK_SUFFIX,
    ChunkClaim,
    ChunkError,
    body_table,
    check_rows,
    read_bytes,
    read_rows,
    split,
    write_chunk,
)
from pipeline.study.config import MAX_POINTS, SweepConfig, axis_names
from pipeline.study.grid import grid_values

#: The index file of a cache directory (the chunk format: cachedir lists it as a chunk).
INDEX_NAME = f"points-index{CHUNK_SUFFIX}"
#: The name an index file's claim holds.
INDEX_CLAIM = "points-index"
#: Verified donor chunks kept in memory at a time (a finer grid asks for each a few times).
DONOR_TABLES = 4

#: Chunk names and the point ranges they hold: ``grid.grid_chunks`` names
#: chunk-<first>-<stop> (points first..stop-1), ``refine._chunk`` refineLL-<first>-<last>-<count>.
_RANGE_NAMES: tuple[tuple[re.Pattern, int], ...] = (
    (re.compile(r"chunk-(\d{10})-(\d{10})"), 0),
    (re.compile(r"refine\d{2}-(\d{10})-(\d{10})-\d+"), 1),
)


def say(message: str) -> None:
    print(f"pipeline sweep: {message}", file=sys.stderr, flush=True)


# ------------------------------------------------------------------ the index of a cache
def grid_table(config: SweepConfig) -> pa.Table:
    """The grid of ``config`` as a table of (name, values): the axes in grid order
    (C order, the last fastest), then every other parameter and initial value as a
    one-value axis. Every name of the model is there, so the table alone gives every
    point's values."""
    names = [axis.name for axis in config.axes]
    values = [np.asarray(axis.values, dtype=np.float64) for axis in config.axes]
    for name in axis_names(config.model.resolve()):
        if name not in names and name in config.fixed:  # initial.along's q_i_0/v_i_0 are neither axes nor fixed
            names.append(name)
            values.append(np.array([float(config.fixed[name])]))
    return pa.table(
        {"name": pa.array(names, pa.string()), "values": pa.array([v.tolist() for v in values], pa.list_(pa.float64()))}
    )


def write_index(
    directory: Path, config: SweepConfig, grid: str, point_key: str, config_file: str | os.PathLike | None = None
) -> None:
    """Write (atomically) the index of the cache ``directory`` of ``config``, whose
    cache key is ``grid``, naming the sweep file ``config_file`` it ran from (resolved;
    ``cachedir.INDEX_CONFIG_KEY``: ``cache list`` and ``cache clean`` count a cache
    whose config file exists as owned, wherever the file lives); nothing when an
    intact one with these keys is there."""
    from pipeline.study.cachedir import INDEX_CONFIG_HASH_KEY, INDEX_CONFIG_KEY, file_hash

    path = directory / INDEX_NAME
    named = str(Path(config_file).resolve()) if config_file is not None else None
    digest = file_hash(Path(named)) if named is not None else None
    extra = ((INDEX_CONFIG_KEY, named), (INDEX_CONFIG_HASH_KEY, digest)) if named is not None and digest else ()
    claim = ChunkClaim(INDEX_CLAIM, grid, np.zeros(0, np.int64), point_key, extra)
    try:
        header, body = split(read_bytes(path))
        recorded = (header.get("grid"), header.get("point_key"), header.get(INDEX_CONFIG_KEY))
        same = recorded == (grid, point_key, named) and header.get(INDEX_CONFIG_HASH_KEY) == (digest if named else None)
        if same:
            body_table(header, body)
            return
    except ChunkError:
        pass
    write_chunk(path, grid_table(config), claim)


@dataclass(frozen=True)
class Donor:
    """A cache directory whose rows may stand for this grid's points: its cache key
    ``grid``, its grid (``names`` and the values of each, in grid order) and its
    chunk files with the half-open point range each may hold (``files``)."""

    directory: Path
    grid: str
    names: tuple[str, ...]
    axes: tuple[np.ndarray, ...]
    files: tuple[tuple[int, int, Path], ...]

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(axis.size for axis in self.axes)

    def locate(self, values: dict[str, np.ndarray]) -> np.ndarray:
        """The donor grid's flat index of each point with ``values`` (every name,
        bit-identical), -1 where the donor grid has no such point."""
        n = values["point"].size
        index = []
        found = np.ones(n, dtype=bool)
        for name, axis in zip(self.names, self.axes, strict=True):
            bits = axis.view(np.int64)
            order = np.argsort(bits, kind="stable")
            wanted = np.ascontiguousarray(values[name], dtype=np.float64).view(np.int64)
            at = np.minimum(np.searchsorted(bits[order], wanted), bits.size - 1)
            found &= bits[order][at] == wanted
            index.append(order[at])
        flat = np.full(n, -1, dtype=np.int64)
        if found.any():
            flat[found] = np.ravel_multi_index(tuple(i[found] for i in index), self.shape)
        return flat

    def values_at(self, points: np.ndarray) -> dict[str, np.ndarray]:
        """Every value at the donor grid's flat indices ``points`` (and ``point``)."""
        if points.size and (points.min() < 0 or points.max() >= int(np.prod(self.shape))):
            raise ChunkError("its point ids lie outside its grid")
        index = np.unravel_index(points, self.shape)
        values = {name: axis[i] for name, axis, i in zip(self.names, self.axes, index, strict=True)}
        return {"point": points, **values}

    def files_for(self, flat: np.ndarray) -> list[Path]:
        """The chunk files whose range holds one of the donor points ``flat``."""
        wanted = np.unique(flat)
        return [path for low, high, path in self.files if np.searchsorted(wanted, low) < np.searchsorted(wanted, high)]


def chunk_files(directory: Path) -> tuple[tuple[int, int, Path], ...]:
    """The chunk files of a cache directory with the point range [low, high) each holds."""
    files = []
    for path in sorted(directory.glob(f"*{CHUNK_SUFFIX}")):
        for pattern, inclusive in _RANGE_NAMES:
            match = pattern.fullmatch(path.name[: -len(CHUNK_SUFFIX)])
            if match:
                files.append((int(match[1]), int(match[2]) + inclusive, path))
                break
    return tuple(files)


def read_donor(directory: Path, point_key: str) -> Donor | None:
    """The donor of cache ``directory`` if its index says it holds rows of
    ``point_key``; None when it has no index or another point key. A damaged index
    raises ChunkError."""
    path = directory / INDEX_NAME
    if not path.is_file() or path.is_symlink():
        return None
    header, body = split(read_bytes(path))
    if header.get("point_key") != point_key or header.get("name") != INDEX_CLAIM:
        return None
    grid = str(header.get("grid"))
    if not directory.name.endswith(grid[:20]):
        raise ChunkError(f"holds grid {grid[:20]!r}, not its directory's")
    table = body_table(header, body)
    if table.column_names != ["name", "values"] or table.column("name").null_count:
        raise ChunkError("not a grid index")
    try:  # a forged index with a valid checksum: every shape of nonsense is damage
        axes = tuple(np.asarray(v, dtype=np.float64) for v in table.column("values").to_pylist())
    except (TypeError, ValueError) as err:
        raise ChunkError(f"axis values that are not numbers ({err})") from None
    if any(axis.ndim != 1 or axis.size == 0 or not np.isfinite(axis).all() for axis in axes):
        raise ChunkError("an axis without values, or with values that are not finite numbers")
    if math.prod(axis.size for axis in axes) > MAX_POINTS:
        raise ChunkError(f"a grid of more than {MAX_POINTS} points")
    names = tuple(table.column("name").to_pylist())
    if len(set(names)) != len(names):
        raise ChunkError("a name twice")
    return Donor(directory, grid, names, axes, chunk_files(directory))


# ------------------------------------------------------------------ reusing rows
class PointReuse:
    """The rows other caches (``donors``) hold for points of ``config``'s grid.

    ``rows(points)`` gives the reusable rows of a chunk's points, in the chunk's
    order, with this grid's point ids; the chunk's other points are computed. Counts
    nothing itself (``ChunkRunner`` counts reused and computed points)."""

    def __init__(self, config: SweepConfig, point_key: str, donors: list[Donor]) -> None:
        self.config, self.point_key, self.donors = config, point_key, donors
        self.model = config.model.resolve()
        self.names = axis_names(self.model)
        self._tables: OrderedDict[Path, tuple[pa.Table, np.ndarray, np.ndarray]] = OrderedDict()
        self._refused: set[Path] = set()

    @classmethod
    def find(cls, config: SweepConfig, root: Path, point_key: str) -> PointReuse:
        """The caches under ``root`` (the ``.cache`` folder) of point key ``point_key``
        (the sweep's own included: chunks of another chunk size are reused too). A
        damaged index is said (one line) and its cache skipped."""
        donors = []
        try:
            entries = sorted(path for path in root.iterdir() if path.is_dir() and not path.is_symlink())
        except OSError:
            entries = []
        names = set(axis_names(config.model.resolve()))
        for directory in entries:
            try:
                donor = read_donor(directory, point_key)
            except ChunkError as err:
                say(f"the point index {directory / INDEX_NAME} is damaged ({' '.join(str(err).split())}); "
                    "not reusing that cache")  # fmt: skip
                continue
            if donor is not None and set(donor.names) == names and len(donor.names) == len(names):
                donors.append(donor)
        return cls(config, point_key, donors)

    def rows(self, points: np.ndarray) -> pa.Table | None:
        """The reusable rows of the grid points ``points`` (a chunk), in that order,
        their point ids this grid's; None when there are none, or when the chunk is
        not batch-independent (then it is computed whole, as without reuse)."""
        if not self.donors or points.size == 0:
            return None
        values = grid_values(self.config, points=points)
        wanted = np.ones(points.size, dtype=bool)
        pieces: list[tuple[np.ndarray, pa.Table]] = []
        for donor in self.donors:
            flat = donor.locate(values)
            if not (wanted & (flat >= 0)).any():
                continue
            for path in donor.files_for(flat[wanted & (flat >= 0)]):
                loaded = self._load(donor, path)
                if loaded is None:
                    continue
                table, ids, order = loaded
                where = np.flatnonzero(wanted & (flat >= 0))
                at = np.minimum(np.searchsorted(ids, flat[where]), ids.size - 1)
                held = ids[at] == flat[where]
                where, taken = where[held], order[at[held]]
                if where.size == 0:
                    continue
                piece = table.take(pa.array(taken))
                same = ~piece.column("inferred").to_numpy(zero_copy_only=False)
                for name in self.names:  # bit-identical values, checked per row
                    stored = piece.column(name).to_numpy().view(np.int64)
                    same &= stored == np.ascontiguousarray(values[name][where]).view(np.int64)
                where, piece = where[same], piece.filter(pa.array(same))
                if where.size == 0:
                    continue
                column = piece.schema.get_field_index("point")
                piece = piece.set_column(column, piece.schema.field("point"), pa.array(points[where], pa.int64()))
                pieces.append((where, piece))
                wanted[where] = False
                if not wanted.any():
                    break
            if not wanted.any():
                break
        if not pieces:
            return None
        where = np.concatenate([w for w, _ in pieces])
        table = pa.concat_tables([piece for _, piece in pieces])
        return table.take(pa.array(np.argsort(where, kind="stable"))).combine_chunks()

    def _load(self, donor: Donor, path: Path) -> tuple[pa.Table, np.ndarray, np.ndarray] | None:
        """A donor chunk's checked rows, its sorted point ids and their row order; None
        when it is damaged (said once), gone, or not batch-independent."""
        if path in self._tables:
            self._tables.move_to_end(path)
            return self._tables[path]
        if path in self._refused:
            return None
        try:
            table = read_rows(path, donor.grid, self.point_key)
            ids = table.column("point").to_numpy()
            check_rows(table, self.model, ids, donor.values_at(ids))
        except ChunkError as err:
            self._refused.add(path)
            if path.is_file():  # one removed meanwhile (its sweep's --force) is no damage
                say(f"cached chunk {path} is damaged ({' '.join(str(err).split())}); not reusing its rows")
            return None
        order = np.argsort(ids, kind="stable")
        self._tables[path] = (table, ids[order], order)
        if len(self._tables) > DONOR_TABLES:
            self._tables.popitem(last=False)
        return self._tables[path]


def assemble(points: np.ndarray, reused: pa.Table, computed: pa.Table) -> pa.Table:
    """A chunk's rows in the order of ``points``: the ``reused`` rows and the
    ``computed`` ones (each in that order among themselves)."""
    both = pa.concat_tables([reused, computed.cast(reused.schema)])
    ids = both.column("point").to_numpy()
    position = np.empty(points.size, dtype=np.int64)
    position[np.argsort(points, kind="stable")] = np.arange(points.size)
    rank = position[np.searchsorted(np.sort(points), ids)]
    return both.take(pa.array(np.argsort(rank, kind="stable"))).combine_chunks()
