"""Results table: schema, atomic Parquet round trip with metadata."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import yaml

from pipeline import __version__
from pipeline.models import get_model
from pipeline.study.config import config_from_dict
from pipeline.study.store import (
    COLUMNS,
    SCHEMA_VERSION,
    columns_for,
    read_metadata,
    read_results,
    results_model,
    to_frame,
    write_results,
)


def _columns(n=5, model=None):
    rng = np.random.default_rng(0)
    columns = {}
    for name, (dtype, _, _) in columns_for(model).items():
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


def test_schema_follows_the_model():
    model = get_model("chain", "cubic", 3)
    schema = columns_for(model)
    names = list(schema)
    assert names[: 1 + 9] == ["point", *model.parameter_names]
    assert names[10:16] == ["q1_0", "q2_0", "q3_0", "v1_0", "v2_0", "v3_0"]
    assert names[16:21] == ["model", "label", "amplitude_q1", "amplitude_q2", "amplitude_q3"]
    assert names[-5:] == ["t_end_used", "dt", "linear_abscissa", "linear_label", "inferred"]
    assert "amplitude_q4" not in schema and schema["q3_0"][1] == "rad" and schema["v3_0"][1] == "rad/s"
    assert schema["eta"][1] == model.spec("eta").unit and schema["tip_mass"][1] == ""
    assert all(description for _, _, description in schema.values())
    assert list(COLUMNS) == list(columns_for(get_model("ziegler", "cubic", 2)))
    assert [n for n in COLUMNS if n.startswith("amplitude_")] == ["amplitude_q1", "amplitude_q2"]


def test_chain_results_round_trip_with_the_model_and_units(tmp_path):
    model = get_model("chain", "exact", 3)
    config = config_from_dict(
        {"model": {"name": "chain", "variant": "exact", "n_links": 3}, "grid": {"q3_0": {"values": [0.1]}}}
    ).to_dict()
    columns = _columns(model=model)
    columns["model"] = ["exact"] * 5
    columns["linear_label"] = ["stable", "flutter", "divergence", "neutral", "stable"]
    frame = to_frame(columns, model)
    path = write_results(frame, tmp_path / "chain.parquet", config)
    back, config_back = read_results(path)
    pd.testing.assert_frame_equal(back, frame)
    assert results_model(config_back).key == model.key == "chain3-exact"
    field = pq.read_schema(path).field("amplitude_q3")
    assert field.metadata[b"unit"] == b"rad" and b"q3" in field.metadata[b"description"]
    assert pq.read_schema(path).field("c").metadata[b"unit"] == model.spec("c").unit.encode()


def test_results_model_reads_the_legacy_variant_and_defaults():
    assert results_model({}).key == "ziegler-cubic"
    assert results_model({"solver": {"model": "exact"}}).key == "ziegler-exact"
    assert results_model({"model": {"name": "chain"}}).key == "chain5-cubic"


def test_a_file_lacking_its_models_columns_is_refused(tmp_path):
    frame = to_frame(_columns())
    path = write_results(frame, tmp_path / "r.parquet", {"model": {"name": "chain", "n_links": 3}})
    with pytest.raises(ValueError, match="lacks the columns"):
        read_results(path)


@pytest.mark.parametrize(("name", "n_links"), [("ziegler", 2), ("chain", 1), ("chain", 7)])
def test_schema_holds_every_feature_the_batch_produces(name, n_links):
    from pipeline.study.simulate import feature_columns

    model = get_model(name, "cubic", n_links)
    schema = columns_for(model)
    assert set(feature_columns(model)) <= set(schema)
    assert [c for c in schema if c.startswith("amplitude_")] == [f"amplitude_q{i}" for i in range(1, n_links + 1)]
