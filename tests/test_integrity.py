"""The checksum of a table's values: the same for the same values however they are
chunked, sliced or dictionary-encoded; different when any value or null changes."""

from __future__ import annotations

import datetime

import numpy as np
import pyarrow as pa
import pytest

from pipeline.study.integrity import (
    DIGEST_KEY,
    DigestMismatch,
    TableDigest,
    check_digest,
    digest_metadata,
    table_digest,
)

#: One column of each kind the digest knows, with a null in each.
COLUMNS = {
    "float": pa.array([1.5, None, -0.0, np.nan, 2.0, 3.0], pa.float64()),
    "int": pa.array([1, 2, None, 4, 5, 6], pa.int64()),
    "bool": pa.array([True, None, False, True, False, True]),
    "text": pa.array(["a", "", None, "stable", "flutter", "é"]),
    "large text": pa.array(["a", "", None, "stable", "flutter", "é"], pa.large_string()),
    "time": pa.array([datetime.datetime(2026, 1, d) if d != 3 else None for d in range(1, 7)], pa.timestamp("s")),
    "date": pa.array([datetime.date(2026, 1, d) if d != 2 else None for d in range(1, 7)], pa.date32()),
    "list": pa.array([[1], [], None, [2, 3], [4], [5]]),
}


def _table(name):
    return pa.table({name: COLUMNS[name]})


@pytest.mark.parametrize("name", list(COLUMNS))
def test_chunking_and_slicing_do_not_change_the_digest(name):
    table = _table(name)
    whole = table_digest(table)
    for cut in range(len(table) + 1):
        pieces = pa.concat_tables([table.slice(0, cut), table.slice(cut)])
        assert table_digest(pieces) == whole
    streamed = TableDigest(table.schema)
    for row in range(len(table)):  # one row at a time, sliced arrays with an offset
        streamed.update(table.slice(row, 1))
    assert streamed.hexdigest() == whole


@pytest.mark.parametrize("name", list(COLUMNS))
def test_a_null_moved_or_filled_changes_the_digest(name):
    column = COLUMNS[name]
    values = column.to_pylist()
    null = values.index(None)
    moved = values[:]
    moved[null], moved[null - 1] = moved[null - 1], None
    filled = values[:]
    filled[null] = values[null - 1]
    whole = table_digest(_table(name))
    for other in (moved, filled):
        assert table_digest(pa.table({name: pa.array(other, column.type)})) != whole


def test_the_name_and_the_value_type_count_but_not_the_encoding():
    text = pa.array(["stable", "flutter", "stable"])
    assert table_digest(pa.table({"a": text})) != table_digest(pa.table({"b": text}))
    assert table_digest(pa.table({"a": text})) == table_digest(pa.table({"a": text.dictionary_encode()}))
    assert table_digest(pa.table({"a": text})) == table_digest(pa.table({"a": text.cast(pa.large_string())}))
    ints = pa.array([1, 2, 3], pa.int64())
    assert table_digest(pa.table({"a": ints})) != table_digest(pa.table({"a": ints.cast(pa.float64())}))


def test_a_string_split_differently_changes_the_digest():
    """Lengths are hashed beside the bytes: ["ab", "c"] is not ["a", "bc"]."""
    assert table_digest(pa.table({"a": ["ab", "c"]})) != table_digest(pa.table({"a": ["a", "bc"]}))


def test_the_record_checks_its_table_and_metadata():
    table = pa.table({"x": [1.0, 2.0]})
    meta = b'{"config": "study: a"}'
    record = digest_metadata(table, meta)[DIGEST_KEY]
    check_digest(table, record, meta)
    with pytest.raises(DigestMismatch, match="do not match their checksum"):
        check_digest(pa.table({"x": [1.0, 2.5]}), record, meta)
    with pytest.raises(DigestMismatch, match="holds 1 rows, its data checksum was made over 2"):
        check_digest(table.slice(0, 1), record, meta)
    for other in (b'{"config": "study: b"}', None):  # an edited config, or none
        with pytest.raises(DigestMismatch, match="its metadata .config, provenance. does not match"):
            check_digest(table, record, other)
    with pytest.raises(ValueError, match="unknown digest algorithm"):
        TableDigest(table.schema, "crc32")


@pytest.mark.parametrize(
    ("record", "says"),
    [(b'{"algorithm": "md5", "digest": "d41d8cd98f00b204e9800998ecf8427e", "rows": 6}',
      "record is of algorithm 'md5'; allowed: sha256"),
     (b'"d41d8cd98f00b204e9800998ecf8427e"', "not a JSON mapping of algorithm, digest, rows, metadata"),
     (b'{"algorithm": "sha256", "digest": "ab", "rows": 6}', "has no checksum of the metadata"),
     (b'{"algorithm": "sha256", "rows": 6, "metadata": "ab"}', "damaged (no digest)"),
     (b'{"algorithm": "sha256", "digest": 5, "rows": "6", "metadata": "ab"}',
      "damaged (digest, rows of the wrong type; allowed: digest: the hex digest")],
)  # fmt: skip
def test_a_bad_record_says_which_field_is_wrong(record, says):
    """An md5 record, a bare hex digest, a record before the metadata checksum: each
    says what it is (not "damaged (TypeError)" / "(KeyError)")."""
    with pytest.raises(DigestMismatch) as refused:
        check_digest(_table("float"), record, b"{}")
    assert says in str(refused.value) and "\n" not in str(refused.value), str(refused.value)
