"""Results table: schema, atomic Parquet round trip with metadata."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline import __version__
from pipeline.study.store import COLUMNS, SCHEMA_VERSION, read_metadata, read_results, to_frame, write_results


def _columns(n=5):
    rng = np.random.default_rng(0)
    columns = {}
    for name, (dtype, _, _) in COLUMNS.items():
        if dtype == "float64":
            columns[name] = rng.normal(size=n)
        elif dtype == "int64":
            columns[name] = np.arange(n)
        elif dtype == "bool":
            columns[name] = np.arange(n) % 2 == 0
    columns["model"] = ["cubic"] * n
    columns["label"] = ["stable", "limit_cycle", "flutter", "neutral", "undetermined"][:n]
    columns["linear_label"] = ["stable", "flutter", "neutral", "stable", "flutter"][:n]
    columns["escape_time"][1] = np.nan
    return columns


def test_round_trip_keeps_dtypes_values_and_metadata(tmp_path):
    frame = to_frame(_columns())
    config = {"study": "x", "grid": {"lam": {"values": [1.0, 2.0]}}}
    path = write_results(frame, tmp_path / "out" / "r.parquet", config)
    back, config_back = read_results(path)
    pd.testing.assert_frame_equal(back, frame)
    assert config_back == config
    info = read_metadata(path)
    assert info["schema_version"] == SCHEMA_VERSION and info["package_version"] == __version__
    assert yaml.safe_load(yaml.safe_dump(config_back)) == config


def test_plain_pandas_gives_the_tidy_frame(tmp_path):
    frame = to_frame(_columns())
    path = write_results(frame, tmp_path / "r.parquet", {})
    plain = pd.read_parquet(path)
    assert list(plain.columns) == list(COLUMNS)
    assert isinstance(plain["label"].dtype, pd.CategoricalDtype)
    assert list(plain["label"].cat.categories) == [
        "stable",
        "limit_cycle",
        "flutter",
        "neutral",
        "undetermined",
    ]


def test_write_is_atomic_and_leaves_no_temporary(tmp_path):
    frame = to_frame(_columns())
    path = tmp_path / "r.parquet"
    write_results(frame, path, {})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.parquet"]
    # a failed write leaves the previous file intact and nothing beside it
    with pytest.raises((TypeError, ValueError, ArithmeticError)):
        write_results(frame.assign(label=object()), path, {})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.parquet"]
    pd.testing.assert_frame_equal(read_results(path)[0], frame)


def test_missing_columns_and_unknown_labels_are_refused():
    columns = _columns()
    del columns["growth_rate"]
    with pytest.raises(KeyError):
        to_frame(columns)
    columns = _columns()
    columns["label"] = ["bogus"] * 5
    with pytest.raises(ValueError, match="allowed"):
        to_frame(columns)


def test_foreign_parquet_is_refused(tmp_path):
    path = tmp_path / "plain.parquet"
    pd.DataFrame({"a": [1]}).to_parquet(path)
    with pytest.raises(ValueError, match="not a pipeline results file"):
        read_results(path)
