"""Results table: schema, atomic Parquet round trip with metadata."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline import __version__
from pipeline.models import get_model
from pipeline.study.config import config_from_dict
from pipeline.study.integrity import DIGEST_KEY, digest_metadata, table_digest
from pipeline.study.store import (
    CATEGORIES,
    COLUMNS,
    SCHEMA_VERSION,
    ResultsError,
    ResultsWriter,
    columns_for,
    read_metadata,
    read_results,
    results_model,
    to_frame,
    to_table,
    write_results,
)


def _columns(n=5, model=None):
    rng = np.random.default_rng(0)
    columns = {}
    for name, (dtype, _, _) in columns_for(model).items():
        if dtype == "float64":
            columns[name] = rng.uniform(0.01, 1.0, size=n)  # in every column's range (ranges.RULES)
        elif dtype == "int64":
            columns[name] = np.arange(n)
        elif dtype == "bool":
            columns[name] = np.arange(n) % 2 == 0
    columns["model"] = ["cubic"] * n
    columns["label"] = (["stable", "limit_cycle", "flutter", "neutral", "undetermined"] * n)[:n]
    columns["linear_label"] = (["stable", "flutter", "neutral", "stable", "flutter"] * n)[:n]
    columns["cycle_status"] = (["not_shot", "converged", "too_long", "not_shot", "decaying"] * n)[:n]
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
    assert list(plain["label"].cat.categories) == list(CATEGORIES["label"])
    assert {"stable", "limit_cycle", "flutter", "neutral", "undetermined"} <= set(CATEGORIES["label"])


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
    assert names[-6:] == ["t_end_used", "dt", "step_checked", "linear_abscissa", "linear_label", "inferred"]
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


# ------------------------------------------------------------ every bad input, one line
def _good_file(tmp_path):
    return write_results(to_frame(_columns()), tmp_path / "good.parquet", {"study": "x"})


def _with_metadata(table, value: bytes):
    return table.replace_schema_metadata({b"pipeline": value})


def _set(table, name, values):
    index = table.schema.get_field_index(name)
    array = values if isinstance(values, pa.Array) else pa.array(values)
    return table.set_column(index, pa.field(name, array.type), array)


def _bad_inputs(tmp_path):
    """name -> (writer of the bad file at a path, a phrase its refusal says)."""
    good = _good_file(tmp_path)
    table = pq.read_table(good)
    info = json.loads(table.schema.metadata[b"pipeline"])
    raw = good.read_bytes()
    bomb = "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{chr(98 + i)}: &{chr(98 + i)} [" + ", ".join([f"*{chr(97 + i)}"] * 10) + "]\n" for i in range(8)
    )
    return {
        "not parquet": (lambda p: p.write_text("lam,mu\n1,2\n"), "not a readable Parquet file"),
        "empty": (lambda p: p.write_bytes(b""), "empty file"),
        "truncated": (lambda p: p.write_bytes(raw[: len(raw) // 2]), "not a readable Parquet file"),
        "footer only damaged": (lambda p: p.write_bytes(raw[:-12] + b"\0" * 8 + raw[-4:]), "Parquet"),
        "no metadata": (lambda p: pq.write_table(table.replace_schema_metadata({}), p), "no 'pipeline' metadata"),
        "no label column": (lambda p: pq.write_table(table.drop(["label"]), p), "lacks the columns ['label']"),
        "schema 99": (
            lambda p: pq.write_table(_with_metadata(table, json.dumps({**info, "schema_version": 99}).encode()), p),
            "schema version 99",
        ),
        "bad JSON metadata": (lambda p: pq.write_table(_with_metadata(table, b"{not json"), p), "damaged"),
        "metadata not a mapping": (lambda p: pq.write_table(_with_metadata(table, b"[1, 2]"), p), "damaged"),
        "config an alias bomb": (
            lambda p: pq.write_table(_with_metadata(table, json.dumps({**info, "config": bomb}).encode()), p),
            "damaged",
        ),
        "zero rows": (lambda p: pq.write_table(table.slice(0, 0), p), "holds no rows"),
        "all-NaN axis": (lambda p: pq.write_table(_set(table, "lam", [np.nan] * 5), p), "column lam is NaN"),
        "an infinite value": (lambda p: pq.write_table(_set(table, "mu", [1, 2, np.inf, 4, 5.0]), p), "mu"),
        "points repeat": (lambda p: pq.write_table(_set(table, "point", [0, 1, 1, 2, 3]), p), "repeat"),
        "axis as text": (lambda p: pq.write_table(_set(table, "lam", list("abcde")), p), "column lam is"),
        "unknown label": (
            lambda p: pq.write_table(_set(table, "label", pa.array(["boom"] * 5).dictionary_encode()), p),
            "boom",
        ),
        "a directory": (lambda p: p.mkdir(), "is a directory"),
        "missing": (lambda p: None, "no such results file"),
    }


NAMES = [
    "not parquet", "empty", "truncated", "footer only damaged", "no metadata", "no label column", "schema 99",
    "bad JSON metadata", "metadata not a mapping", "config an alias bomb", "zero rows", "all-NaN axis",
    "an infinite value", "points repeat", "axis as text", "unknown label", "a directory", "missing",
]  # fmt: skip


@pytest.mark.parametrize("name", NAMES)
def test_every_bad_input_is_one_line_results_error(tmp_path, name):
    make, phrase = _bad_inputs(tmp_path)[name]
    path = tmp_path / "bad.parquet"
    make(path)
    with pytest.raises(ResultsError) as err:
        read_results(path)
    message = str(err.value)
    assert "\n" not in message and str(path) in message and phrase in message and len(message) < 400


def test_the_list_of_bad_inputs_is_complete(tmp_path):
    assert sorted(_bad_inputs(tmp_path)) == sorted(NAMES)


@pytest.mark.parametrize("name", ["not parquet", "truncated", "schema 99", "zero rows", "all-NaN axis", "a directory"])
def test_plot_refuses_bad_input_with_exit_2(tmp_path, capsys, name):
    from pipeline.cli import main

    make, _ = _bad_inputs(tmp_path)[name]
    path = tmp_path / "bad.parquet"
    make(path)
    assert main(["plot", str(path), "--out", str(tmp_path / "chart.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("pipeline plot: error:") and "Traceback" not in err
    assert not (tmp_path / "chart.png").exists()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_damaged_bytes_give_results_error_or_the_table(tmp_path, data):
    """Random damage to a good results file: ResultsError (one line) or the table as
    written (the damage changed no value: the checksum); never another exception."""
    good = tmp_path / "good.parquet"
    if not good.exists():
        _good_file(tmp_path)
    raw = bytearray(good.read_bytes())
    kind = data.draw(st.sampled_from(["flip", "truncate", "splice"]))
    if kind == "flip":
        for _ in range(data.draw(st.integers(1, 8))):
            raw[data.draw(st.integers(0, len(raw) - 1))] ^= 1 << data.draw(st.integers(0, 7))
    elif kind == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    else:
        at = data.draw(st.integers(0, len(raw) - 1))
        patch = data.draw(st.binary(min_size=1, max_size=32))
        raw[at : at + len(patch)] = patch
    path = tmp_path / "damaged.parquet"
    path.write_bytes(bytes(raw))
    try:
        frame, _ = read_results(path)
    except ResultsError as err:
        assert "\n" not in str(err)
    else:
        pd.testing.assert_frame_equal(frame, to_frame(_columns()))


def test_a_streamed_file_has_row_groups_and_the_same_frame(tmp_path, monkeypatch):
    """ResultsWriter: tables in, row groups of ROW_GROUP_ROWS out, never more rows
    held than one group and one table; the file reads back as the whole table."""
    from pipeline.study import store

    monkeypatch.setattr(store, "ROW_GROUP_ROWS", 4)
    table = to_table(_columns(n=5))
    path = tmp_path / "s.parquet"
    with ResultsWriter(path, table.schema, {"study": "s"}) as writer:
        for _ in range(6):
            writer.write(table)
            assert writer._pending_rows < store.ROW_GROUP_ROWS
            assert not path.exists()
        writer.commit()
    assert pq.ParquetFile(path).metadata.num_row_groups == 8  # 30 rows in groups of 4
    frame, config = pd.read_parquet(path), read_metadata(path)["config"]  # points repeat: not read_results
    expected = pd.concat([to_frame(_columns(n=5))] * 6, ignore_index=True)
    pd.testing.assert_frame_equal(frame, expected)
    assert config == {"study": "s"}
    assert pq.read_schema(path).field("growth_rate").metadata[b"unit"] == b"1/s"


def test_a_failed_stream_leaves_nothing(tmp_path):
    table = to_table(_columns(n=5))
    path = tmp_path / "s.parquet"
    with pytest.raises(ValueError, match="another schema"):
        with ResultsWriter(path, table.schema, {}) as writer:
            writer.write(table)
            writer.write(table.drop(["label"]))
    assert list(tmp_path.iterdir()) == []


def test_a_one_point_table_reads_but_plot_says_there_is_nothing_to_draw(tmp_path, capsys):
    """One grid point is a valid table (``info``, ``export`` read it); ``plot`` refuses
    it in one line, exit 2."""
    from test_export import synthetic

    from pipeline.cli import main

    frame, config = synthetic(tmp_path, grid={"lam": {"values": [1.0]}, "mu": {"values": [0.5]}})
    path = write_results(frame, tmp_path / "one.parquet", config.to_dict())
    assert len(read_results(path, grid=True)[0]) == 1
    assert main(["plot", str(path), "--out", str(tmp_path / "chart.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nothing is swept" in err


# ------------------------------------------------------------ provenance (issue 14)
def test_metadata_records_the_engine_used_and_when_and_rows_do_not_depend_on_it(tmp_path, monkeypatch):
    """engine: what solver.engine "auto" resolves to here; computed_at: UTC ISO 8601.
    Two writes of the same frame differ in that metadata only: the rows are the same
    bytes (the Parquet data pages)."""
    import datetime
    import time

    from pipeline.engines.registry import resolve_engine
    from pipeline.study import store
    from pipeline.study.store import provenance

    frame = to_frame(_columns())
    config = {"study": "x", "solver": {"engine": "auto"}}
    now = time.time()
    first = write_results(frame, tmp_path / "a.parquet", config)
    monkeypatch.setattr(
        store, "provenance", lambda config: {**provenance(config), "computed_at": "1970-01-01T00:00:00Z"}
    )
    second = write_results(frame, tmp_path / "b.parquet", config)
    a, b = read_metadata(first), read_metadata(second)
    assert a["engine"] == b["engine"] == resolve_engine("auto") and a["engine"] in ("numba", "numpy")
    assert a["computed_at"] != b["computed_at"] and provenance({}, now=0.0)["computed_at"] == "1970-01-01T00:00:00Z"
    stamp = datetime.datetime.fromisoformat(a["computed_at"].replace("Z", "+00:00"))
    assert stamp.tzinfo is not None and abs(stamp.timestamp() - now) < 60
    assert (
        read_metadata(write_results(frame, tmp_path / "c.parquet", {"solver": {"engine": "numpy"}}))["engine"]
        == "numpy"
    )
    monkeypatch.undo()
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "86400")  # reproducible builds: the same bytes twice
    pinned = [write_results(frame, tmp_path / f"p{i}.parquet", config).read_bytes() for i in range(2)]
    assert pinned[0] == pinned[1] and read_metadata(tmp_path / "p0.parquet")["computed_at"] == "1970-01-02T00:00:00Z"
    assert pq.read_table(first).equals(pq.read_table(second))  # the table, metadata aside
    column_bytes = [pq.ParquetFile(p).metadata.row_group(0).column(0).total_compressed_size for p in (first, second)]
    assert column_bytes[0] == column_bytes[1]


# ------------------------------------------------------------ rows against the stored config
def _grid_file(tmp_path, edit=None):
    """A results file of a 3 x 2 lam-mu grid whose rows are its config's (test_export's
    synthetic table), after ``edit(table) -> table`` on its Arrow table."""
    from test_export import synthetic

    frame, config = synthetic(tmp_path)
    path = write_results(frame, tmp_path / "grid.parquet", config.to_dict())
    if edit is not None:
        table = pq.read_table(path)
        _forge(edit(table).replace_schema_metadata(table.schema.metadata), path)
    return path


def _forge(table, path):
    """Write ``table`` (with its schema metadata) at ``path`` with a checksum of its
    values: a deliberate edit, which only the other checks can refuse."""
    meta = table.schema.metadata or {}
    pq.write_table(table.replace_schema_metadata({**meta, **digest_metadata(table, meta[b"pipeline"])}), path)


GRID_CASES = {
    "a row missing": (lambda t: t.slice(0, 5), "5 rows, but its stored config's grid (lam 3 x mu 2) has 6 points"),
    "a row added": (lambda t: pa.concat_tables([t, _set(t.slice(0, 1), "point", [6])]), "7 rows"),
    "a point off the grid": (lambda t: _set(t, "point", [0, 1, 2, 3, 4, 99]), "row 5 has point 99, outside"),
    "an axis value moved": (
        lambda t: _set(t, "mu", [0.05, 0.15, 0.05, 0.16, 0.05, 0.15]),
        "row 3 (point 3) has mu = 0.16",
    ),
    "a fixed value changed": (lambda t: _set(t, "kappa", [2.0, 2.0, 2.0, 2.0, 2.0, 3.0]), "kappa = 3.0"),
    "rows swapped with their points": (lambda t: _set(t, "point", [1, 0, 2, 3, 4, 5]), "row 0 (point 1) has mu"),
    "another variant": (
        lambda t: _set(t, "model", pa.array(["exact"] * 6).dictionary_encode()),
        "row 0 has model 'exact'",
    ),
}


@pytest.mark.parametrize("case", list(GRID_CASES))
def test_rows_that_are_not_the_stored_configs_grid_are_refused(tmp_path, case):
    edit, phrase = GRID_CASES[case]
    path = _grid_file(tmp_path, edit)
    with pytest.raises(ResultsError) as err:
        read_results(path, grid=True)
    message = str(err.value)
    assert "\n" not in message and message.startswith(str(path)) and phrase in message, message
    read_results(path)  # without grid= the table itself still reads (pandas users get it as it is)


def test_the_shipped_grid_reads_with_the_grid_check(tmp_path):
    frame, config = read_results(_grid_file(tmp_path), grid=True)
    assert len(frame) == 6 and config["study"] == "synthetic"


def test_a_missing_label_is_refused(tmp_path):
    path = tmp_path / "r.parquet"
    table = pq.read_table(_good_file(tmp_path))
    labels = pa.DictionaryArray.from_arrays(pa.array([0, None, 1, 2, 3], pa.int8()), pa.array(CATEGORIES["label"]))
    pq.write_table(_set(table, "label", labels), path)
    with pytest.raises(ResultsError, match=r"column label is missing \(null\) in 1 of 5 rows"):
        read_results(path)


def test_a_basins_table_is_named_as_such(tmp_path):
    from test_export import basins_file

    with pytest.raises(ResultsError, match="a basins table .* `pipeline info`, `plot` and `export` read it"):
        read_results(basins_file(tmp_path))


# ------------------------------------------------------------ temporaries a killed run left
def test_a_new_write_removes_only_its_own_stale_temporaries(tmp_path):
    """Stale: named .<name>.<8 random>.tmp, older than STALE_TEMPORARY_SECONDS, not
    locked. Kept: a young one, one a live writer locks, a link, other names."""
    import os
    import time

    from pipeline.study.store import STALE_TEMPORARY_SECONDS, atomic_path, lock_temporary, unlock_temporary

    path = tmp_path / "r.parquet"
    old = time.time() - 2 * STALE_TEMPORARY_SECONDS
    stale = tmp_path / ".r.parquet.abcd_123.tmp"
    kept = {
        "young": tmp_path / ".r.parquet.young_01.tmp",
        "other output": tmp_path / ".s.parquet.abcd_123.tmp",
        "not our pattern": tmp_path / ".r.parquet.notes.tmp",
        "no dot": tmp_path / "r.parquet.abcd_123.tmp",
        "user file": tmp_path / "r.parquet.tmp",
    }
    for file in (stale, *kept.values()):
        file.write_bytes(b"PAR1")
    locked = atomic_path(path)  # a live writer's (another process's lock behaves the same)
    fd = lock_temporary(locked)
    link = tmp_path / ".r.parquet.linkto_1.tmp"
    link.symlink_to(kept["user file"])
    for file in (stale, locked, link, *(f for name, f in kept.items() if name != "young")):
        os.utime(file, (old, old), follow_symlinks=False)
    try:
        write_results(to_frame(_columns()), path, {})
    finally:
        unlock_temporary(fd)
    assert not stale.exists()
    assert locked.exists() and link.is_symlink() and all(f.exists() for f in kept.values())
    assert read_results(path)[0].shape[0] == 5


@pytest.mark.slow  # a fresh interpreter: 2-8 s on the shared machine
def test_the_temporary_of_a_writer_killed_by_sigkill_goes_at_the_next_write(tmp_path):
    """A real writer process is SIGKILLed inside ResultsWriter (its lock dies with it);
    the next write of that output removes its temporary once it is old enough."""
    import os
    import subprocess
    import sys
    import time

    from pipeline.study.store import STALE_TEMPORARY_SECONDS, temporaries_of

    path = tmp_path / "r.parquet"
    script = (
        "import os, signal, sys; sys.path.insert(0, sys.argv[2])\n"
        "from test_store import _columns\n"
        "from pipeline.study.store import ResultsWriter, to_table\n"
        "table = to_table(_columns())\n"
        "writer = ResultsWriter(sys.argv[1], table.schema, {})\n"
        "writer.write(table)\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    done = subprocess.run([sys.executable, "-c", script, str(path), str(Path(__file__).parent)], timeout=120)
    assert done.returncode == -9 and not path.exists()
    (left,) = temporaries_of(path)
    old = time.time() - 2 * STALE_TEMPORARY_SECONDS
    os.utime(left, (old, old))
    write_results(to_frame(_columns()), path, {})
    assert temporaries_of(path) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["r.parquet"]


def test_a_results_file_never_chooses_a_module_to_import(tmp_path, monkeypatch):
    """A forged config naming ``model.module`` (any importable module: here one that
    leaves a sentinel when imported) is read without importing it."""
    (tmp_path / "evil_module_probe.py").write_text(
        "import pathlib\npathlib.Path(__file__).with_name('IMPORTED').write_text('x')\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    good = _good_file(tmp_path)
    table = pq.read_table(good)
    info = json.loads(table.schema.metadata[b"pipeline"])
    config = yaml.safe_load(info["config"])
    config["model"] = {**(config.get("model") or {}), "module": "evil_module_probe"}
    forged = tmp_path / "forged.parquet"
    pq.write_table(_with_metadata(table, json.dumps({**info, "config": yaml.safe_dump(config)}).encode()), forged)
    assert "module" not in read_metadata(forged)["config"]["model"]
    try:
        read_results(forged, grid=True)
    except ResultsError:
        pass  # the synthetic rows are no grid: refused in one line, which is not the point here
    assert not (tmp_path / "IMPORTED").exists()


# ------------------------------------------------------------ checksum of the values, feature ranges
def _flip_offsets(path, names, per_column=8):
    """Byte offsets spread over the data (pages) of the column chunks of ``names``
    in every row group, from the file's own metadata."""
    meta = pq.ParquetFile(path).metadata
    index = {meta.schema.column(i).name: i for i in range(meta.num_columns)}
    offsets = []
    for group in range(meta.num_row_groups):
        for name in names:
            chunk = meta.row_group(group).column(index[name])
            start = min(o for o in (chunk.dictionary_page_offset, chunk.data_page_offset) if o is not None)
            offsets += [start + chunk.total_compressed_size * (k + 1) // (per_column + 1) for k in range(per_column)]
    return offsets


def test_bit_flips_in_the_data_are_refused_as_changed_or_damaged(tmp_path, monkeypatch):
    """Flipped bits inside the column chunks of a results file (found through its
    metadata): each is refused in one line naming the file, or changed no value read
    (a page header's statistics); those that still parse are refused by the checksum.
    Without the checksum some of them would be read as valid rows."""
    import pipeline.study.store as store

    frame = to_frame(_columns(200))
    good = write_results(frame, tmp_path / "good.parquet", {"study": "x"})
    raw = good.read_bytes()
    path = tmp_path / "flipped.parquet"
    by_checksum, accepted_unchecked = 0, 0
    for offset in _flip_offsets(good, ["amplitude_q1", "growth_rate", "period", "dt", "crossings"], per_column=3):
        damaged = bytearray(raw)
        damaged[offset] ^= 0x10
        path.write_bytes(bytes(damaged))
        try:
            back, _ = read_results(path)
        except ResultsError as err:
            message = str(err)
            assert "\n" not in message and message.startswith(str(path))
            if "changed or damaged" not in message:
                continue
            by_checksum += 1
            if accepted_unchecked:
                continue
            with monkeypatch.context() as patch:
                patch.setattr(store, "verify_digest", lambda *args, **kwargs: None)
                try:
                    read_results(path)
                    accepted_unchecked += 1
                except ResultsError:
                    pass
        else:
            pd.testing.assert_frame_equal(back, frame)  # the flip changed no value
    assert by_checksum >= 5 and accepted_unchecked >= 1, (by_checksum, accepted_unchecked)


def test_one_value_changed_under_the_old_checksum_is_refused(tmp_path):
    """The table rewritten with one in-range value changed and the old footer record:
    refused, the file named and said changed or damaged."""
    good = _good_file(tmp_path)
    table = pq.read_table(good)
    record = pq.read_metadata(good).metadata[DIGEST_KEY]
    values = table.column("amplitude_q1").to_numpy().copy()
    values[3] = np.nextafter(values[3], 1.0)  # one ulp: no other check can see it
    path = tmp_path / "edited.parquet"
    edited = _set(table, "amplitude_q1", values)
    pq.write_table(edited.replace_schema_metadata({**table.schema.metadata, DIGEST_KEY: record}), path)
    with pytest.raises(ResultsError, match="do not match their checksum") as err:
        read_results(path)
    assert str(err.value).startswith(f"{path}: ") and "re-run the sweep, or remove it" in str(err.value)
    with pytest.raises(ResultsError, match="changed or damaged"):
        _read_frame_of(path)  # the sweep's own read-back of its file checks it too
    _forge(edited, path)  # the same rows with their own checksum: a deliberate edit reads
    assert read_results(path)[0]["amplitude_q1"][3] == values[3]


def _read_frame_of(path):
    from pipeline.study.store import read_frame

    return read_frame(path)


def test_an_intact_file_reads_and_its_checksum_is_in_the_footer(tmp_path):
    good = _good_file(tmp_path)
    record = json.loads(pq.read_metadata(good).metadata[DIGEST_KEY])
    table = pq.read_table(good)
    metadata = hashlib.sha256(pq.read_metadata(good).metadata[b"pipeline"]).hexdigest()
    assert record == {"algorithm": "sha256", "digest": table_digest(table), "rows": 5, "metadata": metadata}
    frame, _ = read_results(good)
    pd.testing.assert_frame_equal(frame, to_frame(_columns()))
    pd.testing.assert_frame_equal(_read_frame_of(good), frame)


def test_files_without_the_checksum_or_with_an_edited_config_are_refused(tmp_path):
    """A schema 4 file (before the checksum) or 5 (before cycle_status) is refused with
    "re-run its sweep"; a schema 6 file without its checksum too; and one whose config was edited under the old
    checksum (study x -> y; the reviewer edited t_end 60 -> 90, accepted before the checksum
    covered the metadata)."""
    table = pq.read_table(_good_file(tmp_path))
    info = json.loads(table.schema.metadata[b"pipeline"])
    old = tmp_path / "old.parquet"
    for version in (4, 5):  # 5: no cycle_status column (the shooting's outcome)
        pq.write_table(_with_metadata(table, json.dumps({**info, "schema_version": version}).encode()), old)
        with pytest.raises(ResultsError, match=f"schema version {version}, this pipeline reads 6 .* re-run its sweep"):
            read_results(old)
    newer = tmp_path / "newer.parquet"
    pq.write_table(_with_metadata(table, json.dumps({**info, "schema_version": SCHEMA_VERSION + 1}).encode()), newer)
    with pytest.raises(ResultsError, match="written by a newer pipeline: read it with that version"):
        read_results(newer)
    stripped = tmp_path / "stripped.parquet"
    pq.write_table(table, stripped)  # schema 5 metadata, the footer's checksum dropped
    with pytest.raises(ResultsError, match="no checksum of its values .files of its version carry one.; the file was"):
        read_results(stripped)
    footer = dict(pq.read_metadata(_good_file(tmp_path)).metadata)
    footer.pop(b"ARROW:schema", None)
    edited = json.loads(footer[b"pipeline"])
    edited["config"] = edited["config"].replace("study: x", "study: y")
    assert edited["config"] != json.loads(footer[b"pipeline"])["config"]
    forged = tmp_path / "forged.parquet"
    pq.write_table(table.replace_schema_metadata({**footer, b"pipeline": json.dumps(edited).encode()}), forged)
    with pytest.raises(ResultsError, match="its metadata .config, provenance. does not match its checksum"):
        read_results(forged)


@pytest.mark.parametrize(
    "record",
    [b"{", b"[1]", b'{"algorithm": "md5", "digest": "x", "rows": 5}', b'{"algorithm": "sha256", "rows": 5}',
     b'{"algorithm": "sha256", "digest": "x", "rows": 4}', b"x" * 5000],
)  # fmt: skip
def test_a_damaged_checksum_record_is_one_line(tmp_path, record):
    table = pq.read_table(_good_file(tmp_path))
    path = tmp_path / "r.parquet"
    pq.write_table(table.replace_schema_metadata({**table.schema.metadata, DIGEST_KEY: record}), path)
    with pytest.raises(ResultsError, match="changed or damaged") as err:
        read_results(path)
    assert "\n" not in str(err.value) and len(str(err.value)) < 300


OUT_OF_RANGE = [
    ("amplitude_q1", np.inf, ">= 0 or NaN"),
    ("amplitude_q2", -5.0, ">= 0 or NaN"),
    ("dt", -1.0, "> 0"),
    ("dt", np.nan, "> 0"),
    ("t_end_used", 0.0, "> 0"),
    ("crossings", -7, "a whole number >= 0"),
    ("turns", -1, "a whole number >= 0"),
    ("envelope_spread", 1.5, ">= 0 and <= 1 or NaN"),
    ("escape_time", -np.inf, ">= 0 or NaN"),
    ("period", 0.0, "> 0 or NaN"),
    ("floquet_max", -0.5, ">= 0 or NaN"),
    ("growth_rate", np.inf, "any finite value or NaN"),
]


@pytest.mark.parametrize(("name", "bad", "allowed"), OUT_OF_RANGE)
def test_a_feature_out_of_its_range_is_refused_naming_the_column(tmp_path, name, bad, allowed):
    """A value outside its column's range, with a valid checksum (a forged table):
    one line naming the file, the column, the first bad row's value and the range."""
    table = pq.read_table(_good_file(tmp_path))
    values = table.column(name).to_numpy().copy()
    values[2] = bad
    path = tmp_path / "bad.parquet"
    _forge(_set(table, name, values), path)
    with pytest.raises(ResultsError) as err:
        read_results(path)
    message = str(err.value)
    assert message == f"{path}: column {name} has {values[2].item()!r} at row 2 (1 of 5 rows); allowed: {allowed}"


@pytest.mark.parametrize(("name", "n_links"), [("ziegler", 2), ("chain", 5)])
def test_every_numeric_column_has_a_range_or_is_a_grid_value(name, n_links):
    """The rule table covers each feature column of each model (a new column without
    a rule fails here); grid values are checked finite by the reader instead."""
    from pipeline.study.ranges import rule_for
    from pipeline.study.store import ranged_columns

    model = get_model(name, "cubic", n_links)
    grid = {*model.parameter_names, *model.initial_names}
    numeric = [c for c, (dtype, _, _) in columns_for(model).items() if dtype in ("float64", "int64") and c not in grid]
    assert ranged_columns(model) == numeric and "dt" in numeric and f"amplitude_q{n_links}" in numeric
    assert [c for c in numeric if rule_for(c) is None] == []


def test_the_shipped_kinds_of_value_are_allowed():
    """What the writer produces for a run that never measured a feature (NaN), a rest
    state (0) and an escape (a finite time) passes; +-inf and negatives do not."""
    from pipeline.study.ranges import RULES

    assert RULES["escape_time"].allowed(np.array([np.nan, 0.0, 14.4])).all()
    assert RULES["period"].allowed(np.array([np.nan, 1.98])).all()
    assert not RULES["period"].allowed(np.array([np.inf, -np.inf, 0.0, -1.0])).any()
    assert RULES["crossings"].allowed(np.array([0, 7440])).all()
    assert not RULES["crossings"].allowed(np.array([-1])).any()


_VALUES = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=40, deadline=None)
@given(
    values=st.lists(_VALUES, min_size=1, max_size=40),
    labels=st.lists(st.sampled_from(CATEGORIES["label"]), min_size=40, max_size=40),
    cut=st.integers(0, 40),
    which=st.integers(0, 39),
)
def test_the_digest_is_of_the_values_not_their_chunking(values, labels, cut, which):
    """The same rows give the same digest in one chunk or two (as row groups read
    back); changing any one value's bits changes it."""
    n = len(values)
    dictionary = pa.array(list(CATEGORIES["label"]))
    codes = pa.array([CATEGORIES["label"].index(x) for x in labels[:n]], pa.int8())
    table = pa.table({"x": pa.array(values, pa.float64()), "n": pa.array(range(n), pa.int64()),
                      "label": pa.DictionaryArray.from_arrays(codes, dictionary)})  # fmt: skip
    cut = min(cut, n)
    split = pa.concat_tables([table.slice(0, cut), table.slice(cut)])
    assert table_digest(split) == table_digest(table) == table_digest(table.combine_chunks())
    row = which % n
    bits = np.array(values, dtype=np.float64).view(np.uint64)
    bits[row] ^= np.uint64(1)
    changed = table.set_column(0, "x", pa.array(bits.view(np.float64)))
    assert table_digest(changed) != table_digest(table)
    decoded = table.set_column(2, "label", table.column("label").cast(pa.string()))
    assert table_digest(decoded) == table_digest(table)  # categories hash as their values


def test_the_digest_survives_row_groups_of_a_streamed_file(tmp_path, monkeypatch):
    """A file streamed in several row groups reads back with its checksum intact."""
    import pipeline.study.store as store

    monkeypatch.setattr(store, "ROW_GROUP_ROWS", 7)
    frame = to_frame(_columns(30))
    path = write_results(frame, tmp_path / "groups.parquet", {})
    assert pq.ParquetFile(path).metadata.num_row_groups == 5
    pd.testing.assert_frame_equal(read_results(path)[0], frame)


def test_a_folder_no_file_can_be_made_in_is_named_not_the_temporary(tmp_path, monkeypatch):
    """A read-only folder (EROFS from mkstemp, as on a read-only mount, which root's
    permissions cannot fake): the error names the output and its folder, as the
    up-front checks say 'cannot write in <folder>', never the random temporary."""
    import errno
    import tempfile

    from pipeline.study.store import FolderNotWritable, write_atomic_bytes

    def read_only(prefix="", suffix="", dir=None):  # noqa: A002 (mkstemp's keyword)
        raise OSError(errno.EROFS, "Read-only file system", f"{dir}/{prefix}kixa5pno{suffix}")

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    target = tmp_path / "romnt" / "chart.png"
    with pytest.raises(FolderNotWritable) as caught:
        write_atomic_bytes(target, b"png")
    assert isinstance(caught.value, OSError) and caught.value.filename == str(target)
    assert str(caught.value) == f"{target}: cannot write in {target.parent} (Read-only file system)"
    assert ".tmp" not in str(caught.value) and not target.exists()


def test_a_name_that_looks_like_a_number_reads_back_as_written(tmp_path):
    """study '1e3' (quoted, as the loader asks): YAML 1.1's safe_dump wrote it bare and the
    stored config read back as 1000.0, a bad study name; every such string round-trips."""
    from pipeline.study.config import dump_yaml, load_yaml

    config = {"study": "1e3", "description": "2.5e3", "names": ["017", "0x10", "1:20", "yes"], "a": 1e-6, "b": True}
    assert load_yaml(dump_yaml(config)) == config
    path = write_results(to_frame(_columns()), tmp_path / "r.parquet", {"study": "1e3", "description": "2.5e3"})
    assert read_metadata(path)["config"]["study"] == "1e3" and read_results(path)[1]["description"] == "2.5e3"


# ------------------------------------------------------------ whose results a file holds
def test_a_results_file_is_replaced_only_by_the_sweep_it_came_from(tmp_path):
    """check_output(study=config): a file recording its sweep file (SOURCE_KEY) is an
    earlier output of a sweep of that file only (edited or not); a sweep not from a
    file (a dict) replaces it when study name and model match."""
    from dataclasses import replace

    from pipeline.study.store import SOURCE_KEY, OutputPathError, check_output, chunk_schema, stored_sources

    mine, other = tmp_path / "mine.yaml", tmp_path / "other.yaml"
    mine.write_text("study: x\n")
    other.write_text("study: x\n")
    out = tmp_path / "r.parquet"
    config = config_from_dict({"study": "x", "grid": {"lam": {"values": [1.0]}}, "output": str(out)})
    with ResultsWriter(out, chunk_schema(), config.to_dict(), source=mine) as writer:
        writer.write(to_table(_columns(2)))
        writer.commit()
    assert read_metadata(out)[SOURCE_KEY] == "mine.yaml"  # relative to the results' folder
    assert stored_sources(out) == {mine.resolve()}
    assert check_output(out, "results", study=replace(config, source=mine)) == out
    mine.write_text("study: x\ndescription: edited\n")  # edited: still the same sweep file
    assert check_output(out, "results", study=replace(config, source=mine)) == out
    with pytest.raises(OutputPathError) as refused:
        check_output(out, "results", study=replace(config, source=other))
    assert str(refused.value) == (
        f"{out}: holds the results of study 'x' from {mine.resolve()}, not of this sweep file {other.resolve()}; "
        "not replaced (choose another output, or --force replaces it)"
    )
    assert check_output(out, "results", study=replace(config, source=other), force=True) == out
    chain_here = config_from_dict(
        {"study": "x", "model": {"name": "chain", "n_links": 3}, "grid": {"lam": {"values": [1.0]}}}
    )
    with pytest.raises(OutputPathError, match="of model ziegler-cubic, not of this study's model chain3-cubic"):
        check_output(out, "results", study=replace(chain_here, source=mine))  # the same file, --model chain
    assert check_output(out, "results", study=config) == out  # pipeline.sweep(dict): same name and model
    chain = config_from_dict(
        {"study": "x", "model": {"name": "chain", "n_links": 3}, "grid": {"lam": {"values": [1.0]}}}
    )
    with pytest.raises(OutputPathError, match="of model ziegler-cubic, not of this study's model chain3-cubic"):
        check_output(out, "results", study=chain)
    with pytest.raises(OutputPathError, match="holds the results of study 'x', not of this study 'y'"):
        check_output(out, "results", study=replace(config, study="y"))


def test_a_moved_project_keeps_its_results_source(tmp_path):
    """The source is recorded relative to the results' folder: a project directory
    moved (or cloned) as a whole still replaces its own results without --force."""
    from dataclasses import replace

    from pipeline.study.store import check_output, chunk_schema

    project = tmp_path / "a"
    (project / "configs").mkdir(parents=True)
    (project / "results").mkdir()
    (project / "configs" / "s.yaml").write_text("study: x\n")
    out = project / "results" / "s.parquet"
    config = config_from_dict({"study": "x", "grid": {"lam": {"values": [1.0]}}})
    with ResultsWriter(out, chunk_schema(), config.to_dict(), source=project / "configs" / "s.yaml") as writer:
        writer.write(to_table(_columns(2)))
        writer.commit()
    moved = project.rename(tmp_path / "b")
    sweep = replace(config, source=moved / "configs" / "s.yaml")
    assert check_output(moved / "results" / "s.parquet", "results", study=sweep) == moved / "results" / "s.parquet"


def test_a_link_loop_or_a_dangling_link_says_what_it_is(tmp_path):
    (tmp_path / "a.parquet").symlink_to("b.parquet")
    (tmp_path / "b.parquet").symlink_to("a.parquet")
    (tmp_path / "d.parquet").symlink_to("gone.parquet")
    with pytest.raises(ResultsError, match=r"a\.parquet: a symbolic link loop \(it never reaches a file\)"):
        read_results(tmp_path / "a.parquet")
    with pytest.raises(ResultsError, match=r"d\.parquet: a symbolic link to gone\.parquet, which does not exist"):
        read_results(tmp_path / "d.parquet")
    with pytest.raises(ResultsError, match="no such results file"):
        read_results(tmp_path / "none.parquet")


def test_the_owner_is_read_from_checksummed_metadata_only(tmp_path):
    """A results file whose `source` was edited under its old checksum record is not
    trusted to say who owns it: another sweep file is refused (hostile 53: it was
    replaced without --force)."""
    import json as _json
    from dataclasses import replace

    import pyarrow.parquet as pq

    from pipeline.study.integrity import DIGEST_KEY
    from pipeline.study.store import METADATA_KEY, OutputPathError, check_output, chunk_schema, footer_metadata

    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text("study: x\n")
    b.write_text("study: x\n")
    out = tmp_path / "r.parquet"
    config = config_from_dict({"study": "x", "grid": {"lam": {"values": [1.0]}}})
    with ResultsWriter(out, chunk_schema(), config.to_dict(), source=a) as writer:
        writer.write(to_table(_columns(2)))
        writer.commit()
    table = pq.read_table(out)
    meta = dict(table.schema.metadata)
    meta[DIGEST_KEY] = footer_metadata(out)[DIGEST_KEY]  # the old record, kept
    info = _json.loads(meta[METADATA_KEY])
    info["source"] = "b.yaml"  # forged: the record still holds the old metadata's digest
    meta[METADATA_KEY] = _json.dumps(info).encode()
    pq.write_table(table.replace_schema_metadata(meta), out)
    with pytest.raises(OutputPathError, match="does not match its checksum"):
        check_output(out, "results", study=replace(config, source=b))
    assert check_output(out, "results", study=replace(config, source=b), force=True) == out


def test_a_results_file_behind_a_linked_folder_keeps_its_owner(tmp_path):
    """results/ a link to archive/v3 (another depth): the sweep file is recorded
    relative to the folder as the results path names it, so the next rerun of the
    same sweep file replaces the file (review 52: it was refused)."""
    from dataclasses import replace

    from pipeline.study.store import check_output, chunk_schema, stored_sources

    (tmp_path / "configs").mkdir()
    (tmp_path / "archive" / "v3").mkdir(parents=True)
    (tmp_path / "results").symlink_to(tmp_path / "archive" / "v3")
    sweep_file = tmp_path / "configs" / "s.yaml"
    sweep_file.write_text("study: x\n")
    out = tmp_path / "results" / "s.parquet"
    config = replace(config_from_dict({"study": "x", "grid": {"lam": {"values": [1.0]}}}), source=sweep_file)
    with ResultsWriter(out, chunk_schema(), config.to_dict(), source=sweep_file) as writer:
        writer.write(to_table(_columns(2)))
        writer.commit()
    assert stored_sources(out) == {sweep_file.resolve()}
    assert check_output(out, "results", study=config) == out.resolve()


def test_the_store_does_not_import_the_simulation():
    """The store knows the table's schema, not the physics: importing it (in a fresh
    interpreter) does not import pipeline.study.simulate (the cycle_status table is
    the leaf pipeline.study.cycle_status)."""
    import subprocess
    import sys

    script = "import sys, pipeline.study.store; print('pipeline.study.simulate' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"
