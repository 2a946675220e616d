"""The chunk cache's files: each one says what it holds, and nothing is used unchecked.

A chunk file is three parts: a magic line, one line of JSON (the *claim*) and the
body, an Arrow IPC stream of the chunk's rows. The claim names the chunk, the
grid it belongs to (the sweep's cache key: config fingerprint, engine, code and
model digests), its row count, first and last point, the SHA-256 of its point ids
and the size and SHA-256 of the body bytes. Reading checks, in order: the magic,
the claim against what the caller expects, the body's size and checksum, that the
body parses, then the rows themselves (``check_rows``): the columns of the
model's schema, the point ids, every parameter and initial value against the
grid, the category dictionaries and every feature in its physical range
(``pipeline.study.ranges``, as for a results file). Any failure is a ChunkError (one line); a
file that passes is exactly what was written for that chunk of that grid.

The claim also carries the sweep's *point key* (``sweep.point_key``: what a row's
numbers depend on besides its own parameter and initial values), so that another
grid's sweep may reuse rows (``pipeline.study.reuse``): ``read_rows`` reads a
chunk whose points are not known beforehand, with the same checks.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from pipeline.models import Model
from pipeline.study.ranges import RangeViolation, check_ranges
from pipeline.study.store import CATEGORIES, columns_for, ranged_columns, write_atomic_bytes

#: First line of every chunk file; the number is the format's version.
MAGIC = b"PIPELINE-CHUNK 1\n"
#: Longest claim line read (bytes): a claim is about 400 bytes.
MAX_CLAIM_BYTES = 4096
#: Suffix of the cached chunks.
CHUNK_SUFFIX = ".chunk"


class ChunkError(ValueError):
    """A chunk file that is missing, damaged or not the chunk asked for; ``str()`` is
    one line saying which check failed."""


def points_digest(points: np.ndarray) -> str:
    """SHA-256 (hex) of point ids as little-endian int64."""
    return hashlib.sha256(np.ascontiguousarray(points, dtype="<i8").tobytes()).hexdigest()


@dataclass(frozen=True)
class ChunkClaim:
    """What a chunk file must hold: chunk ``name`` of the grid with cache key ``grid``,
    the flat grid indices ``points`` in this order."""

    name: str
    grid: str
    points: np.ndarray
    point_key: str = ""  # sweep.point_key of the rows ("" : not checked on reading)
    #: Further (key, text) pairs the header carries, not checked on reading (a cache
    #: index's sweep file: ``reuse.write_index``).
    extra: tuple[tuple[str, str], ...] = ()

    def header(self, body: bytes) -> dict:
        points = np.asarray(self.points)
        return dict(self.extra) | {
            "name": self.name,
            "grid": self.grid,
            "point_key": self.point_key,
            "rows": int(points.size),
            "first": int(points[0]) if points.size else None,
            "last": int(points[-1]) if points.size else None,
            "points_sha256": points_digest(points),
            "body_bytes": len(body),
            "body_sha256": hashlib.sha256(body).hexdigest(),
        }


def encode(table: pa.Table, claim: ChunkClaim) -> bytes:
    """The bytes of a chunk file holding ``table`` under ``claim``."""
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    body = sink.getvalue().to_pybytes()
    line = json.dumps(claim.header(body), sort_keys=True, separators=(",", ":")).encode()
    return MAGIC + line + b"\n" + body


def write_chunk(path: Path, table: pa.Table, claim: ChunkClaim) -> None:
    """Store ``table`` as chunk ``claim`` at ``path`` atomically (temporary name, rename)."""
    write_atomic_bytes(path, encode(table, claim))


def remove(path: Path) -> None:
    """Remove whatever occupies a chunk's name (a file, a link, a directory)."""
    if path.is_symlink() or path.is_file():
        path.unlink(missing_ok=True)
    elif path.is_dir():
        shutil.rmtree(path)
    elif os.path.lexists(path):
        path.unlink(missing_ok=True)


def split(data: bytes) -> tuple[dict, bytes]:
    """The claim (header) and the body of chunk file bytes ``data``; ChunkError when
    there is no chunk header or it does not parse (the body is not checked here)."""
    if not data:
        raise ChunkError("empty file")
    if not data.startswith(MAGIC):
        raise ChunkError("not a chunk file (no chunk header)")
    end = data.find(b"\n", len(MAGIC), len(MAGIC) + MAX_CLAIM_BYTES)
    if end < 0:
        raise ChunkError("truncated or damaged header")
    try:
        header = json.loads(data[len(MAGIC) : end])
        if not isinstance(header, dict):
            raise TypeError("not a mapping")
    except (ValueError, TypeError) as err:
        raise ChunkError(f"damaged header ({type(err).__name__})") from None
    return header, data[end + 1 :]


def _expect(header: dict, expected: dict, keys: tuple[str, ...]) -> None:
    for key in keys:
        if header.get(key) != expected[key]:
            raise ChunkError(f"holds {key} {str(header.get(key))[:40]!r}, expected {str(expected[key])[:40]!r}")


def body_table(header: dict, body: bytes) -> pa.Table:
    """The Arrow table of ``body`` if its size and SHA-256 are those ``header`` claims."""
    if header.get("body_bytes") != len(body):
        raise ChunkError(f"body is {len(body)} bytes, its header says {str(header.get('body_bytes'))[:20]}")
    if header.get("body_sha256") != hashlib.sha256(body).hexdigest():
        raise ChunkError("body checksum (SHA-256) does not match")
    try:
        with pa.ipc.open_stream(pa.py_buffer(body)) as reader:
            return reader.read_all()
    except (pa.ArrowException, OSError, ValueError) as err:
        raise ChunkError(f"body is not an Arrow stream ({type(err).__name__})") from None


#: The claim fields a reader checks against the chunk it asked for.
CLAIM_KEYS: tuple[str, ...] = ("name", "grid", "rows", "first", "last", "points_sha256")


def decode(data: bytes, claim: ChunkClaim) -> pa.Table:
    """The table in the chunk file bytes ``data`` if they are chunk ``claim``, intact
    (its point key too, when the claim names one)."""
    header, body = split(data)
    keys = CLAIM_KEYS + (("point_key",) if claim.point_key else ())
    _expect(header, claim.header(b""), keys)
    return body_table(header, body)


def read_bytes(path: Path) -> bytes:
    """The bytes of the chunk file at ``path`` (a regular file, not a link), read no
    further than its claim says it holds; ChunkError otherwise."""
    if path.is_symlink() or not path.is_file():
        raise ChunkError("a directory in its place" if path.is_dir() else "not a regular file")
    try:
        size = path.stat().st_size
        with path.open("rb") as handle:
            head = handle.read(len(MAGIC) + MAX_CLAIM_BYTES)
            end = head.find(b"\n", len(MAGIC))
            # the claimed body size bounds what is read: a huge stray file is not slurped
            claimed = _claimed_size(head[len(MAGIC) : end]) if head.startswith(MAGIC) and end > 0 else None
            if claimed is not None and size != end + 1 + claimed:
                raise ChunkError(f"file is {size} bytes, its header says {end + 1 + claimed}")
            return head + handle.read()
    except OSError as err:
        raise ChunkError(f"cannot be read ({err.strerror})") from None


def read_chunk(path: Path, claim: ChunkClaim) -> pa.Table:
    """The table stored at ``path`` if it is chunk ``claim``, intact; ChunkError otherwise."""
    return decode(read_bytes(path), claim)


def read_rows(path: Path, grid: str, point_key: str) -> pa.Table:
    """The rows stored at ``path`` if it is an intact chunk of the grid with cache key
    ``grid`` and of point key ``point_key``, whatever its name and points: the claim
    must hold the row count, first and last point and SHA-256 of the point ids the
    body holds. (A reader of another study's chunks does not know which points it
    holds beforehand; ``check_rows`` then checks the rows against that grid.)"""
    header, body = split(read_bytes(path))
    _expect(header, {"grid": grid, "point_key": point_key}, ("grid", "point_key"))
    table = body_table(header, body)
    if "point" not in table.column_names or table.column("point").type != pa.int64():
        raise ChunkError("its rows have no point ids")
    points = table.column("point").to_numpy()
    _expect(header, ChunkClaim(str(header.get("name")), grid, points, point_key).header(b""), CLAIM_KEYS)
    return table


def _claimed_size(line: bytes) -> int | None:
    try:
        size = json.loads(line).get("body_bytes")
    except (ValueError, AttributeError):
        return None
    return size if isinstance(size, int) and size >= 0 else None


def check_rows(table: pa.Table, model: Model, points: np.ndarray, values: dict[str, np.ndarray]) -> None:
    """The rows of a chunk are the grid points ``points`` of ``model``'s schema, with
    every parameter and initial value equal to the grid's ``values`` (from
    ``grid.grid_values``) and every feature in its range (``ranges.RULES``). Raises
    ChunkError naming the first difference."""
    schema = columns_for(model)
    if table.column_names != list(schema):
        raise ChunkError("its columns are not the model's results schema")
    if table.num_rows != points.size:
        raise ChunkError(f"{table.num_rows} rows, expected {points.size}")
    for name, (dtype, _, _) in schema.items():
        column = table.column(name)
        if dtype == "category":
            if not pa.types.is_dictionary(column.type):
                raise ChunkError(f"column {name} is not categorical")
            for piece in column.chunks:
                if piece.dictionary.to_pylist() != list(CATEGORIES[name]):
                    raise ChunkError(f"column {name} has other categories")
                bounds = pc.min_max(piece.indices)
                low, high = bounds["min"].as_py(), bounds["max"].as_py()
                if piece.null_count or (len(piece) and not 0 <= low <= high < len(CATEGORIES[name])):
                    raise ChunkError(f"column {name} has codes outside its categories")
        elif column.type != pa.from_numpy_dtype(np.dtype(dtype)) or column.null_count:
            raise ChunkError(f"column {name} is {column.type}, expected {dtype}")
    try:
        check_ranges(lambda name: table.column(name).to_numpy(), ranged_columns(model))
    except RangeViolation as err:
        raise ChunkError(str(err)) from None
    for name, expected in values.items():
        if name not in schema:  # a grid axis that is no model column (initial.along's amplitude)
            continue
        stored = table.column(name).to_numpy()
        if not np.array_equal(stored, expected):
            which = "point ids" if name == "point" else f"column {name}"
            raise ChunkError(f"{which} differ from the grid's")
