"""A checksum of a table's values that does not depend on how a file encodes them.

A results Parquet file carries ``TableDigest`` of its rows in its footer's key-value
metadata (``DIGEST_KEY``); reading the file computes it again over the rows as read
and compares (``pipeline.study.store``). The digest is over the *values*, column by
column in table order, not over file bytes: the same rows give the same digest
whatever the row groups, compression or page layout, and a damaged byte anywhere
that changes a value read back (a data page, a dictionary, the footer's offsets or
counts) changes it. The chunk cache hashes its files' bytes instead
(``pipeline.study.chunks``: an Arrow IPC body has one encoding, the one it was
written in), with the same hash function.

Canonical form of a column: its name, its type (a categorical column as its value
type: its values are hashed decoded, so the dictionary and index width do not
count) and row count, then three SHA-256 streams fed chunk by chunk, so that the
chunking does not matter: ``values`` (fixed-width values as little-endian bytes,
booleans one byte each, the bytes of strings end to end), ``sizes`` (each string's
length, int64) and ``nulls`` (the row index of each null, int64; a null's value is
hashed as 0 or ""). The file's digest is SHA-256 of the JSON list of every column's
name, type, rows and its three stream digests. The record (``record``) also holds the
digest of the file's pipeline metadata bytes (the config and provenance the rows claim
to come from): an edited config under the old values is refused too.

Cost: SHA-256 runs at about 1 GB/s on one core of the shared machine (its CPU has
SHA instructions; no other hashlib hash is faster there): 0.28 s for 10^6 rows of
the two-bar model (42 columns, 296 MB of values), 0.5-0.85 x reading that table
from Parquet into pandas (2026-12-15, ratios in one process, noisy machine).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable

import numpy as np
import pyarrow as pa

#: Key of the digest record in a Parquet file's footer metadata.
DIGEST_KEY = b"pipeline.digest"
#: The hash written; a record naming another one than ALGORITHMS holds is refused.
ALGORITHM = "sha256"
ALGORITHMS: dict[str, Callable[[], hashlib._Hash]] = {"sha256": hashlib.sha256}
#: How each algorithm is named in messages.
ALGORITHM_NAMES: dict[str, str] = {"sha256": "SHA-256"}
#: Longest digest record read (bytes): a record is about 100 bytes.
MAX_RECORD_BYTES = 1024


def _type_name(kind: pa.DataType) -> str:
    """The canonical name of a column type: a dictionary as its value type, large
    strings and binaries as the plain ones (the values are what is hashed)."""
    if pa.types.is_dictionary(kind):
        return _type_name(kind.value_type)
    if pa.types.is_large_string(kind):
        return "string"
    if pa.types.is_large_binary(kind):
        return "binary"
    return str(kind)


class _ColumnDigest:
    """The three hash streams of one column (see the module docstring)."""

    def __init__(self, name: str, kind: pa.DataType, algorithm: str) -> None:
        self.name, self.kind, self.rows = name, _type_name(kind), 0
        self.values, self.sizes, self.nulls = (ALGORITHMS[algorithm]() for _ in range(3))

    def update(self, chunk: pa.Array) -> None:
        if pa.types.is_dictionary(chunk.type):
            chunk = chunk.dictionary_decode()
        if chunk.null_count:
            rows = np.flatnonzero(chunk.is_null().to_numpy(zero_copy_only=False)) + self.rows
            self.nulls.update(rows.astype("<i8"))
            chunk = _filled(chunk)
        self.rows += len(chunk)
        kind = chunk.type
        if pa.types.is_boolean(kind):
            self.values.update(chunk.to_numpy(zero_copy_only=False).astype(np.uint8))
        elif pa.types.is_integer(kind) or pa.types.is_floating(kind):
            self._update_fixed(chunk)
        elif pa.types.is_temporal(kind) and kind.bit_width in (32, 64):
            self._update_fixed(chunk.view(pa.int64() if kind.bit_width == 64 else pa.int32()))
        elif _is_text(kind):
            self._update_text(chunk)
        else:  # nested or rare types: each value's repr, with its length
            for value in chunk.to_pylist():
                text = repr(value).encode()
                self.sizes.update(np.int64(len(text)).astype("<i8").tobytes())
                self.values.update(text)

    def _update_fixed(self, chunk: pa.Array) -> None:
        values = chunk.to_numpy()
        self.values.update(np.ascontiguousarray(values, dtype=values.dtype.newbyteorder("<")))

    def _update_text(self, chunk: pa.Array) -> None:
        if not len(chunk):
            return
        wide = pa.types.is_large_string(chunk.type) or pa.types.is_large_binary(chunk.type)
        _, offsets, data = chunk.buffers()
        ends = np.frombuffer(offsets, dtype="<i8" if wide else "<i4")[chunk.offset : chunk.offset + len(chunk) + 1]
        self.sizes.update(np.diff(ends).astype("<i8"))
        if data is not None:
            self.values.update(memoryview(data)[int(ends[0]) : int(ends[-1])])

    def summary(self) -> list:
        streams = (self.values, self.sizes, self.nulls)
        return [self.name, self.kind, self.rows, *(stream.hexdigest() for stream in streams)]


def _filled(chunk: pa.Array) -> pa.Array:
    """``chunk`` with its nulls as "", False or 0 (their rows are hashed apart);
    other types as they are (their nulls hash as their repr, None)."""
    kind = chunk.type
    if _is_text(kind):
        return chunk.fill_null("")
    if pa.types.is_boolean(kind):
        return chunk.fill_null(False)
    if pa.types.is_integer(kind) or pa.types.is_floating(kind):
        return chunk.fill_null(0)
    if pa.types.is_temporal(kind) and kind.bit_width in (32, 64):  # as its integers
        return chunk.view(pa.int64() if kind.bit_width == 64 else pa.int32()).fill_null(0)
    return chunk


def _is_text(kind: pa.DataType) -> bool:
    types = pa.types
    return types.is_string(kind) or types.is_large_string(kind) or types.is_binary(kind) or types.is_large_binary(kind)


class TableDigest:
    """The digest of the rows of tables of one schema fed in order (``update``): the
    same as that of their concatenation, however they are chunked."""

    def __init__(self, schema: pa.Schema, algorithm: str = ALGORITHM) -> None:
        if algorithm not in ALGORITHMS:
            raise ValueError(f"unknown digest algorithm {algorithm!r}; allowed: {', '.join(ALGORITHMS)}")
        self.algorithm = algorithm
        self.names = list(schema.names)
        self._columns = [_ColumnDigest(field.name, field.type, algorithm) for field in schema]

    def update(self, table: pa.Table) -> None:
        if table.column_names != self.names:
            raise ValueError("a table of other columns cannot be added to this digest")
        for column, state in zip(table.columns, self._columns, strict=True):
            for chunk in column.chunks:
                state.update(chunk)

    def hexdigest(self) -> str:
        summary = json.dumps([state.summary() for state in self._columns], separators=(",", ":"))
        return ALGORITHMS[self.algorithm](summary.encode()).hexdigest()

    def record(self, metadata: bytes) -> bytes:
        """The digest record stored under DIGEST_KEY (JSON: algorithm, digest, rows, and
        ``metadata``, the digest of the file's pipeline metadata bytes ``metadata``: the
        config and provenance the rows claim to come from are checked with them)."""
        rows = self._columns[0].rows if self._columns else 0
        return json.dumps(
            {"algorithm": self.algorithm, "digest": self.hexdigest(), "rows": rows,
             "metadata": ALGORITHMS[self.algorithm](metadata).hexdigest()}
        ).encode()  # fmt: skip


def table_digest(table: pa.Table, algorithm: str = ALGORITHM) -> str:
    """The digest (hex) of the rows of ``table`` (module docstring)."""
    digest = TableDigest(table.schema, algorithm)
    digest.update(table)
    return digest.hexdigest()


def digest_metadata(table: pa.Table, metadata: bytes) -> dict[bytes, bytes]:
    """The footer metadata entry that makes a file of ``table`` with the pipeline
    metadata bytes ``metadata`` checkable."""
    digest = TableDigest(table.schema)
    digest.update(table)
    return {DIGEST_KEY: digest.record(metadata)}


class DigestMismatch(ValueError):
    """The rows read are not those the digest record was made of; ``str()`` says what
    differs (without the file's name, which the caller adds)."""


#: The fields of a digest record (``TableDigest.record``), and what each holds.
RECORD_FIELDS: dict[str, str] = {
    "algorithm": f"one of {', '.join(ALGORITHMS)}",
    "digest": "the hex digest of the values",
    "rows": "the row count",
    "metadata": "the hex digest of the pipeline metadata",
}


def parse_record(record: bytes) -> tuple[str, str, int, str]:
    """(algorithm, digest, rows, metadata digest) of a digest record; DigestMismatch
    (one line: which field is missing or wrong, what is allowed) otherwise."""
    if len(record) > MAX_RECORD_BYTES:
        raise DigestMismatch("its data checksum record is damaged (too long)")
    try:
        stored = json.loads(record)
    except (ValueError, RecursionError):
        stored = None
    if not isinstance(stored, dict):
        fields = ", ".join(RECORD_FIELDS)
        raise DigestMismatch(f"its data checksum record is damaged (not a JSON mapping of {fields})")
    algorithm = stored.get("algorithm")
    if "algorithm" in stored and (not isinstance(algorithm, str) or algorithm not in ALGORITHMS):
        shown = repr(algorithm)[:40]
        raise DigestMismatch(
            f"its data checksum record is of algorithm {shown}; allowed: {', '.join(ALGORITHMS)} "
            "(what this pipeline writes)"
        )
    missing = [name for name in RECORD_FIELDS if name not in stored]
    if missing == ["metadata"]:
        raise DigestMismatch(
            "its data checksum record has no checksum of the metadata (a development version before it covered "
            "the config wrote it)"
        )
    if missing:
        raise DigestMismatch(f"its data checksum record is damaged (no {', '.join(missing)})")
    algorithm, digest, rows, meta = (stored[name] for name in RECORD_FIELDS)
    wrong = [name for name, value in (("digest", digest), ("metadata", meta)) if not isinstance(value, str)]
    wrong += ["rows"] if type(rows) is not int else []
    if wrong:
        raise DigestMismatch(
            f"its data checksum record is damaged ({', '.join(wrong)} of the wrong type; allowed: "
            + "; ".join(f"{name}: {RECORD_FIELDS[name]}" for name in wrong)
            + ")"
        )
    return algorithm, digest, rows, meta


def check_digest(table: pa.Table, record: bytes, metadata: bytes | None) -> None:
    """``table`` (the rows as read) and the pipeline metadata bytes ``metadata`` (None:
    missing) have the digests ``record`` (DIGEST_KEY's value) states; DigestMismatch
    otherwise, also for a record that does not parse (``parse_record``)."""
    algorithm, digest, rows, meta = parse_record(record)
    if metadata is None or ALGORITHMS[algorithm](metadata).hexdigest() != meta:
        name = ALGORITHM_NAMES[algorithm]
        raise DigestMismatch(f"its metadata (config, provenance) does not match its checksum ({name})")
    if rows != table.num_rows:
        raise DigestMismatch(f"it holds {table.num_rows} rows, its data checksum was made over {rows}")
    if table_digest(table, algorithm) != digest:
        raise DigestMismatch(f"its values do not match their checksum ({ALGORITHM_NAMES[algorithm]})")
