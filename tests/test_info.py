"""`pipeline info`'s description of a results file: its values' checksum."""

from __future__ import annotations

import json

import pyarrow.parquet as pq
from test_export import synthetic  # tests/ is on sys.path (pytest rootdir-relative import)

from pipeline.study.info import info_lines, results_info
from pipeline.study.store import write_results


def test_info_says_the_values_were_checked_against_their_checksum(tmp_path):
    frame, config = synthetic(tmp_path)
    path = write_results(frame, config.output, config.to_dict())
    info = results_info(path)
    assert info["checksum"] == "sha256" and info["schema_version"] == 5
    assert "  checksum     SHA-256 of the values, verified" in info_lines(info)


def test_info_of_a_file_from_before_checksums_says_it_has_none(tmp_path):
    frame, config = synthetic(tmp_path)
    path = write_results(frame, config.output, config.to_dict())
    table = pq.read_table(path)
    meta = json.loads(table.schema.metadata[b"pipeline"])
    old = table.replace_schema_metadata({b"pipeline": json.dumps({**meta, "schema_version": 4}).encode()})
    pq.write_table(old, path)  # as the previous version wrote it: schema 4, no checksum
    info = results_info(path)
    assert info["checksum"] is None and info["schema_version"] == 4
    assert any(line.startswith("  checksum     none (written before") for line in info_lines(info))
