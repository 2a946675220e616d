"""`pipeline info`'s description of a results file: its values' checksum."""

from __future__ import annotations

from test_export import synthetic  # tests/ is on sys.path (pytest rootdir-relative import)

from pipeline.study.info import info_lines, results_info
from pipeline.study.store import write_results


def test_info_says_the_values_were_checked_against_their_checksum(tmp_path):
    frame, config = synthetic(tmp_path)
    path = write_results(frame, config.output, config.to_dict())
    info = results_info(path)
    assert info["checksum"] == "sha256" and info["schema_version"] == 6
    assert "  checksum     SHA-256 of the values, verified" in info_lines(info)
