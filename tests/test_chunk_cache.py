"""The chunk cache trusts nothing on disk: every chunk file is checked against what
it claims and what the grid says; a damaged one is recomputed (said on stderr),
never used, never a crash; the final table has one row per grid point."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.study import sweep as sweep_module
from pipeline.study.chunks import CHUNK_SUFFIX, ChunkClaim, ChunkError, check_rows, decode, encode, read_rows
from pipeline.study.config import config_from_dict
from pipeline.study.grid import grid_values
from pipeline.study.store import chunk_schema, to_table
from pipeline.study.sweep import SweepIntegrityError, Tally, cache_directory, cache_key, run_sweep

GRID = "0" * 64  # a grid key (any hex digest)


def _rows(config, points):
    """A chunk's table: the grid's own values, made-up features in their ranges (ranges.RULES)."""
    model = config.model.resolve()
    values = grid_values(config, points=points)
    n = points.size
    columns = {name: np.linspace(0.5, 1.0, n) for name in chunk_schema(model).names}
    columns.update(values)
    columns.update(model=["cubic"] * n, label=["stable"] * n, linear_label=["flutter"] * n, inferred=np.zeros(n, bool),
                   cycle_status=["not_shot"] * n)  # fmt: skip
    for name in ("envelope_groups", "crossings"):
        columns[name] = np.arange(n)
    return to_table(columns, model)


@pytest.fixture
def config(smoke_dict):
    return config_from_dict(smoke_dict, source="test.yaml")


@pytest.fixture
def encoded(config):
    points = np.arange(2, 4)
    claim = ChunkClaim("chunk-0000000002-0000000004", GRID, points)
    table = _rows(config, points)
    return encode(table, claim), claim, table


def test_an_intact_chunk_reads_back_exactly(encoded):
    data, claim, table = encoded
    assert decode(data, claim).equals(table, check_metadata=True)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_any_damage_is_refused_or_harmless(encoded, data):
    """Bit flips anywhere, truncation, appended or random bytes: ChunkError, or (never
    seen, but allowed) exactly the table that was written. Nothing else escapes."""
    raw, claim, table = encoded
    kind = data.draw(st.sampled_from(["flip", "truncate", "append", "random", "splice"]))
    damaged = bytearray(raw)
    if kind == "flip":
        for _ in range(data.draw(st.integers(1, 20))):
            i = data.draw(st.integers(0, len(raw) - 1))
            damaged[i] ^= 1 << data.draw(st.integers(0, 7))
    elif kind == "truncate":
        damaged = damaged[: data.draw(st.integers(0, len(raw) - 1))]
    elif kind == "append":
        damaged += data.draw(st.binary(min_size=1, max_size=64))
    elif kind == "random":
        damaged = bytearray(data.draw(st.binary(max_size=4096)))
    else:  # a run of random bytes written over the middle
        i = data.draw(st.integers(0, len(raw) - 1))
        patch = data.draw(st.binary(min_size=1, max_size=64))
        damaged[i : i + len(patch)] = patch
    if bytes(damaged) == raw:
        return
    try:
        back = decode(bytes(damaged), claim)
    except ChunkError as err:
        assert "\n" not in str(err)
    else:
        assert back.equals(table)


def test_a_chunk_of_another_range_or_grid_is_refused(encoded):
    data, claim, _ = encoded
    with pytest.raises(ChunkError, match="name"):
        decode(data, ChunkClaim("chunk-0000000004-0000000006", GRID, np.arange(4, 6)))
    with pytest.raises(ChunkError, match="grid"):
        decode(data, ChunkClaim(claim.name, "1" * 64, claim.points))
    with pytest.raises(ChunkError, match="first"):
        decode(data, ChunkClaim(claim.name, GRID, np.array([3, 2])))  # same count and ends, other order


def test_a_claimed_point_key_is_checked(encoded):
    data, claim, table = encoded
    keyed = ChunkClaim(claim.name, claim.grid, claim.points, "1" * 64)
    with pytest.raises(ChunkError, match="point_key"):
        decode(data, keyed)  # written without one
    assert decode(encode(table, keyed), keyed).equals(table)


def test_rows_of_unknown_points_are_read_with_the_same_checks(config, tmp_path):
    """read_rows (a donor chunk of another grid: its points are not known beforehand)
    takes them from the body and checks them against the claim."""
    points = np.arange(2, 4)
    table = _rows(config, points)
    path = tmp_path / "chunk-0000000002-0000000004.chunk"
    key = "1" * 64
    path.write_bytes(encode(table, ChunkClaim(path.stem, GRID, points, key)))
    assert read_rows(path, GRID, key).equals(table)
    with pytest.raises(ChunkError, match="point_key"):
        read_rows(path, GRID, "2" * 64)
    with pytest.raises(ChunkError, match="grid"):
        read_rows(path, "f" * 64, key)
    path.write_bytes(encode(table, ChunkClaim(path.stem, GRID, np.arange(3, 5), key)))  # claims other points
    with pytest.raises(ChunkError, match="first"):
        read_rows(path, GRID, key)
    raw = bytearray(encode(table, ChunkClaim(path.stem, GRID, points, key)))
    raw[-30] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(ChunkError, match="checksum"):
        read_rows(path, GRID, key)


def test_rows_are_checked_against_the_grid(config):
    model = config.model.resolve()
    points = np.arange(2, 4)
    table = _rows(config, points)
    check_rows(table, model, points, grid_values(config, points=points))
    with pytest.raises(ChunkError, match="point ids"):
        check_rows(table, model, np.arange(0, 2), grid_values(config, points=np.arange(0, 2)))
    lam = table.schema.get_field_index("lam")
    shifted = table.set_column(lam, table.schema.field(lam), pa.array([1.0, 99.0]))
    with pytest.raises(ChunkError, match="column lam"):
        check_rows(shifted, model, points, grid_values(config, points=points))
    with pytest.raises(ChunkError, match="columns"):
        check_rows(table.drop(["label"]), model, points, grid_values(config, points=points))
    with pytest.raises(ChunkError, match="rows"):
        check_rows(table.slice(0, 1), model, points, grid_values(config, points=points))


@pytest.mark.parametrize(("name", "bad"), [("amplitude_q1", -5.0), ("dt", -1.0), ("crossings", -7), ("period", np.inf)])
def test_a_chunk_whose_feature_is_out_of_range_is_refused(config, name, bad):
    """A chunk with a valid checksum but a feature outside its range (a forged or
    buggy file): ChunkError naming the column, so the chunk is recomputed."""
    model = config.model.resolve()
    points = np.arange(2, 4)
    table = _rows(config, points)
    index = table.schema.get_field_index(name)
    values = table.column(name).to_numpy().copy()
    values[1] = bad
    edited = table.set_column(index, table.schema.field(index), pa.array(values))
    with pytest.raises(ChunkError, match=f"column {name} has .* at row 1 .*; allowed: "):
        check_rows(edited, model, points, grid_values(config, points=points))


def test_the_final_table_has_one_row_per_point(config):
    points = np.arange(0, 2)
    table = _rows(config, points)
    tally = Tally(6)
    tally.add(table)
    with pytest.raises(SweepIntegrityError, match="more than one row"):
        tally.add(table)
    with pytest.raises(SweepIntegrityError, match="4 of 6 grid points have no row"):
        tally.check()
    with pytest.raises(SweepIntegrityError, match="outside the grid"):
        Tally(1).add(table)


# ----------------------------------------------------------------- the sweep itself
@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """A finished tiny sweep: its frame and its cache, to copy into each test."""
    root = tmp_path_factory.mktemp("reference")
    data = {
        "study": "tiny",
        "grid": {"lam": {"values": [1.0, 4.0, 15.0]}, "mu": {"values": [0.1, 2.0]}},
        "solver": {"t_end": 200, "engine": "numpy"},
        "run": {"chunk_size": 2, "n_jobs": 1, "backend": "sequential"},
        "output": str(root / "tiny.parquet"),
    }
    outcome = run_sweep(config_from_dict(data), progress=False)
    return data, root, outcome.frame


def _copy(reference, tmp_path):
    data, root, frame = reference
    shutil.copytree(root / ".cache", tmp_path / ".cache")
    config = config_from_dict({**data, "output": str(tmp_path / "tiny.parquet")})
    directory = cache_directory(config)
    return config, directory, frame, sorted(directory.glob(f"*{CHUNK_SUFFIX}"))


def _flip(path, count=20, at=200):
    raw = bytearray(path.read_bytes())
    for i in range(at, at + count):
        raw[i] ^= 0xFF
    path.write_bytes(bytes(raw))


DAMAGE = {
    "copied over another": lambda chunks: shutil.copy(chunks[0], chunks[1]),
    "20 bytes XORed": lambda chunks: _flip(chunks[1]),
    "one bit of the body": lambda chunks: _flip(chunks[1], count=1, at=chunks[1].stat().st_size - 50),
    "truncated": lambda chunks: os.truncate(chunks[1], chunks[1].stat().st_size // 2),
    "random bytes": lambda chunks: chunks[1].write_bytes(np.random.default_rng(1).bytes(3000)),
    "empty": lambda chunks: chunks[1].write_bytes(b""),
    "a directory": lambda chunks: (chunks[1].unlink(), chunks[1].mkdir(), (chunks[1] / "x").write_text("x")),
    "a dangling link": lambda chunks: (chunks[1].unlink(), chunks[1].symlink_to(chunks[1].parent / "nowhere")),
}


@pytest.mark.slow  # > 1.5 s: the default run stays under 2 min on the 2-core machine
@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_chunk_is_recomputed_and_said(reference, tmp_path, capsys, damage):
    config, _, frame, chunks = _copy(reference, tmp_path)
    DAMAGE[damage](chunks)
    outcome = run_sweep(config, progress=False)
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and chunks[1].name in lines[0] and "recomputing" in lines[0]
    assert (outcome.computed_chunks, outcome.cached_chunks) == (1, 2)
    pd.testing.assert_frame_equal(outcome.frame, frame)
    if damage == "a directory":  # the recomputed chunk replaced it and is intact
        assert run_sweep(config, progress=False).computed_chunks == 0
        assert capsys.readouterr().err == ""


@pytest.mark.slow
def test_a_chunk_of_another_grid_is_not_used(reference, tmp_path, capsys):
    """The same chunk name under another config's cache (another t_end): refused."""
    config, directory, frame, chunks = _copy(reference, tmp_path)
    other = config.with_overrides({"solver.t_end": 300})
    assert cache_key(other) != cache_key(config)
    target = cache_directory(other)
    target.mkdir(parents=True)
    shutil.copy(chunks[0], target / chunks[0].name)
    outcome = run_sweep(other, progress=False)
    assert outcome.computed_chunks == 3 and "grid" in capsys.readouterr().err


@pytest.mark.slow
def test_a_chunk_damaged_after_the_check_is_recomputed_when_streamed(reference, tmp_path, capsys):
    config, _, frame, chunks = _copy(reference, tmp_path)
    chunks[2].unlink()

    def damage_another(chunk):  # chunk 0 was found intact before this one was computed
        if chunk.name == chunks[2].stem:
            chunks[0].write_bytes(b"garbage")

    outcome = run_sweep(config, progress=False, on_chunk=damage_another)
    assert outcome.computed_chunks == 2 and chunks[0].name in capsys.readouterr().err
    pd.testing.assert_frame_equal(outcome.frame, frame)


def test_a_grid_point_twice_writes_nothing(reference, tmp_path, monkeypatch):
    """If rows ever came twice (a bug), the final check refuses them: no file."""
    config, _, _, _ = _copy(reference, tmp_path)
    original = sweep_module.ChunkRunner.tables

    def twice(self, chunks):
        yield from original(self, chunks)
        yield from original(self, chunks[:1])

    monkeypatch.setattr(sweep_module.ChunkRunner, "tables", twice)
    with pytest.raises(SweepIntegrityError):
        run_sweep(config, progress=False)
    assert not config.output.exists() and not list(tmp_path.glob(".tiny.parquet.*"))


@pytest.mark.slow  # > 1.5 s: the default run stays under 2 min on the 2-core machine
def test_refinement_checks_its_chunks_too(tmp_path, capsys):
    data = {
        "grid": {"lam": {"values": [0.5, 0.75, 1.0]}, "mu": {"values": [0.5, 1.0, 2.0]}},  # all stable
        "solver": {"t_end": 200, "engine": "numpy"},
        "run": {"chunk_size": 4, "backend": "sequential"},
        "refine": {"levels": 1},
        "output": str(tmp_path / "ref.parquet"),
    }
    config = config_from_dict(data)
    first = run_sweep(config, progress=False)
    assert list(first.frame["point"]) == list(range(9)) and first.frame["inferred"].any()
    chunks = sorted(cache_directory(config).glob(f"refine*{CHUNK_SUFFIX}"))
    _flip(chunks[0])
    again = run_sweep(config, progress=False)
    assert again.computed_chunks == 1 and chunks[0].name in capsys.readouterr().err
    pd.testing.assert_frame_equal(again.frame, first.frame)
