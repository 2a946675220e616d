"""Sweeps: determinism across n_jobs, chunk sizes and backends; resume; cache."""

from __future__ import annotations

import contextlib

import pandas as pd
import pytest

from pipeline.study.config import config_from_dict
from pipeline.study.store import read_results
from pipeline.study.sweep import cache_directory, run_sweep


class Interrupt(Exception):
    pass


def _config(smoke_dict, **run):
    data = {**smoke_dict, "run": {**smoke_dict["run"], **run}}
    return config_from_dict(data, source="test.yaml")


@pytest.mark.slow  # > 1.5 s: the default run stays under 2 min on the 2-core machine
def test_sweep_writes_labelled_rows_with_metadata(smoke_dict):
    outcome = run_sweep(_config(smoke_dict), progress=False)
    frame, config = read_results(outcome.path)
    assert len(frame) == 6 and config["study"] == "tiny"
    by_point = frame.set_index(["lam", "mu"])["label"]
    assert by_point[(1.0, 0.1)] == "stable"  # the paper's stable case
    assert by_point[(4.0, 2.0)] == "limit_cycle"  # the paper's limit cycle
    assert by_point[(15.0, 0.1)] == "flutter"
    assert list(frame["point"]) == list(range(6))
    assert outcome.label_counts()["flutter"] >= 1
    assert (outcome.computed_points, outcome.reused_points, outcome.cached_points) == (6, 0, 0)
    assert outcome.summary().startswith(f"wrote {outcome.path}: 6 runs in ") and "6 computed" in outcome.summary()


@pytest.mark.slow
def test_same_numbers_whatever_n_jobs_and_chunk_size(smoke_dict):
    reference = run_sweep(_config(smoke_dict, chunk_size=6), progress=False).frame
    for run in (
        {"chunk_size": 1, "backend": "loky", "n_jobs": 2},
        {"chunk_size": 3, "backend": "threads", "n_jobs": 2},
        {"chunk_size": 4, "backend": "sequential"},
    ):
        # each in a folder of its own: no cache to reuse rows from (pipeline.study.reuse)
        output = smoke_dict["output"].replace("tiny.parquet", f"run{run['chunk_size']}/tiny.parquet")
        outcome = run_sweep(_config({**smoke_dict, "output": output}, **run), progress=False)
        assert outcome.computed_points == 6
        pd.testing.assert_frame_equal(outcome.frame, reference, check_exact=True)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.filterwarnings("ignore::ResourceWarning")
def test_same_numbers_on_a_dask_cluster(smoke_dict, tmp_path):
    pytest.importorskip("distributed")
    reference = run_sweep(_config(smoke_dict, chunk_size=6), progress=False).frame
    output = str(tmp_path / "dask" / "dask.parquet")  # a folder of its own: nothing to reuse
    config = _config({**smoke_dict, "output": output}, backend="dask", n_jobs=2, chunk_size=2)
    outcome = run_sweep(config, progress=False)
    assert outcome.computed_points == 6
    pd.testing.assert_frame_equal(outcome.frame, reference, check_exact=True)


@pytest.mark.slow
def test_interrupted_sweep_resumes_without_recomputing(smoke_dict):
    config = _config(smoke_dict)
    finished = []

    def stop_after_two(chunk):
        finished.append(chunk.name)
        if len(finished) == 2:
            raise Interrupt

    with pytest.raises(Interrupt):
        run_sweep(config, progress=False, on_chunk=stop_after_two)
    assert not config.output.exists()  # nothing half-written
    resumed = run_sweep(config, progress=False)
    assert (resumed.cached_chunks, resumed.computed_chunks) == (2, 1)
    again = run_sweep(config, progress=False)
    assert (again.cached_chunks, again.computed_chunks) == (3, 0)
    assert (again.cached_points, again.computed_points, again.reused_points) == (6, 0, 0)
    assert "nothing computed (6 from this study's cache" in again.summary() and "runs/s" not in again.summary()
    fresh = run_sweep(config, progress=False, force=True)
    assert fresh.computed_chunks == 3
    pd.testing.assert_frame_equal(resumed.frame, fresh.frame)


def test_cache_key_follows_the_numbers_not_the_run_settings(smoke_dict):
    base = _config(smoke_dict)
    assert cache_directory(base) == cache_directory(_config(smoke_dict, n_jobs=2))
    changed = config_from_dict({**smoke_dict, "solver": {**smoke_dict["solver"], "t_end": 300}})
    assert cache_directory(base) != cache_directory(changed)


@pytest.mark.slow
def test_refined_sweep_fills_every_cell_and_agrees_with_the_full_grid(tmp_path):
    """A lam-mu grid across the flutter boundary: refinement runs fewer points and
    labels almost every cell as the full grid does; ran rows are identical."""
    data = {
        "grid": {"lam": {"start": 0.5, "stop": 4.5, "num": 17}, "mu": {"start": 0.1, "stop": 2.1, "num": 9}},
        "solver": {"t_end": 200, "t_max": 800, "engine": "numpy"},
        "run": {"chunk_size": 64, "backend": "sequential"},
        "output": str(tmp_path / "full.parquet"),
    }
    full = run_sweep(config_from_dict(data), progress=False).frame
    # in a folder of its own, so that it computes its points (beside full.parquet it
    # would reuse them all: tests/test_reuse.py)
    output = str(tmp_path / "refined" / "ref.parquet")
    refined_config = config_from_dict({**data, "refine": {"levels": 2}, "output": output})
    refined = run_sweep(refined_config, progress=False).frame
    assert list(refined["point"]) == list(range(len(full)))
    ran = ~refined["inferred"]
    assert ran.sum() < len(full)
    assert (refined["label"] == full["label"]).mean() >= 0.95
    pd.testing.assert_frame_equal(refined[ran].reset_index(drop=True), full[ran].reset_index(drop=True))
    # inferred rows keep their own coordinates and exact linear columns
    assert (refined["linear_abscissa"] == full["linear_abscissa"]).all()
    again = run_sweep(refined_config, progress=False)
    assert again.computed_chunks == 0 and again.computed_points == 0


@pytest.mark.slow
def test_a_chain_sweep_over_an_initial_coordinate(tmp_path):
    """Any model, any axis: the 3-link chain over lam and q3_0; the table follows the
    model and the file gives the model back."""
    from pipeline.study.store import columns_for, results_model

    data = {
        "model": {"name": "chain", "n_links": 3},
        "grid": {"lam": {"values": [0.1, 1.5]}, "q3_0": {"values": [0.01, 0.05]}},
        "parameters": {"mu": 0.5},
        "solver": {"t_end": 400, "t_max": 1600, "engine": "numpy"},
        "run": {"chunk_size": 2, "backend": "sequential"},
        "output": str(tmp_path / "chain.parquet"),
    }
    config = config_from_dict(data)
    outcome = run_sweep(config, progress=False)
    frame, stored = read_results(outcome.path)
    model = results_model(stored)
    assert model.key == "chain3-cubic" and list(frame.columns) == list(columns_for(model))
    assert list(frame["q3_0"]) == [0.01, 0.05, 0.01, 0.05] and (frame["q2_0"] == 0.01).all()
    assert (frame["amplitude_q3"] >= 0).all() and set(frame["model"]) == {"cubic"}
    low, high = frame[frame.lam == 0.1], frame[frame.lam == 1.5]
    assert (low["label"] == "stable").all() and (low["linear_label"] == "stable").all()
    assert (high["linear_label"] == "flutter").all() and (high["label"] != "stable").all()


def test_cache_key_follows_the_model(smoke_dict):
    base = _config(smoke_dict)
    keys = {
        cache_directory(base.with_overrides(overrides))
        for overrides in (
            {},
            {"model.variant": "exact"},
            {"model.name": "chain", "model.n_links": 2},
            {"model.name": "chain", "model.n_links": 3},
        )  # fmt: skip
    }
    assert len(keys) == 4


@pytest.mark.slow
def test_streamed_row_groups_give_the_same_table_and_counts(smoke_dict, tmp_path, monkeypatch):
    """The results file streamed in row groups of 4 rows (chunks of 2) is the same
    table as in one group; the outcome's counts, taken from the stream, are the
    table's; above EAGER_FRAME_POINTS the frame is read only when asked for."""
    import pyarrow.parquet as pq

    from pipeline.study import store, sweep

    reference = run_sweep(_config(smoke_dict), progress=False)
    monkeypatch.setattr(store, "ROW_GROUP_ROWS", 4)
    monkeypatch.setattr(sweep, "EAGER_FRAME_POINTS", 0)
    config = _config({**smoke_dict, "output": str(tmp_path / "groups.parquet")})
    outcome = run_sweep(config, progress=False)
    assert pq.ParquetFile(outcome.path).metadata.num_row_groups == 2
    assert not outcome._frame  # not read yet
    frame = outcome.frame
    pd.testing.assert_frame_equal(frame, reference.frame)
    assert outcome.points == len(frame) == 6
    assert outcome.label_counts() == {str(k): int(v) for k, v in frame["label"].value_counts(sort=False).items()}
    agreement = ((frame["label"] == "stable") == (frame["linear_label"] == "stable")).mean()
    assert outcome.metrics()["agreement_with_linear"] == agreement
    assert pq.read_schema(outcome.path).field("lam").metadata[b"unit"] == b""
    assert pq.read_schema(outcome.path).field("growth_rate").metadata[b"unit"] == b"1/s"
    assert read_results(outcome.path)[1]["study"] == "tiny"


def test_a_sweep_along_a_direction_writes_and_rereads_its_amplitude_axis(tmp_path):
    """initial.along: the table holds the amplitude axis (rad, in the field metadata)
    beside the actual starts q(0) = amplitude * direction, and a rerun from the cache
    passes the chunk and grid checks (both crashed on the amplitude axis once)."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = {
        "study": "along",
        "model": {"name": "ziegler", "variant": "cubic"},
        "grid": {"lam": {"values": [1.0, 2.0]}, "amplitude": {"values": [0.05, 0.2]}},
        "parameters": {"mu": 0.5},
        "initial": {"along": {"direction": [1.0, -0.5]}},
        "solver": {"t_end": 40, "t_max": 40, "engine": "numpy", "certify": False},
        "output": str(tmp_path / "along.parquet"),
    }
    first = run_sweep(config_from_dict(data, source="along.yaml"), progress=False)
    frame, _ = read_results(first.path, grid=True)
    np.testing.assert_array_equal(frame["q1_0"], frame["amplitude"])  # max |q_i(0)| = |q1(0)|
    np.testing.assert_array_equal(frame["q2_0"], -0.5 * frame["amplitude"])
    field = pq.read_schema(first.path).field("amplitude")
    assert field.metadata[b"unit"] == b"rad"
    again = run_sweep(config_from_dict(data, source="along.yaml"), progress=False)
    assert (again.computed_points, again.cached_points) == (0, 4)
    pd.testing.assert_frame_equal(again.frame, first.frame, check_exact=True)
    # Rows that contradict the stored along config are refused: no amplitude column, or
    # starts that are not amplitude x direction.
    from pipeline.study.store import ResultsError

    table = pq.read_table(first.path)
    pq.write_table(table.drop(["amplitude"]), tmp_path / "no_axis.parquet")
    with pytest.raises(ResultsError, match="no column 'amplitude'"):
        read_results(tmp_path / "no_axis.parquet", grid=True)
    index = table.schema.get_field_index("q2_0")
    moved = table.set_column(index, table.schema.field(index), pa.array(table.column("q2_0").to_numpy() + 0.01))
    pq.write_table(moved, tmp_path / "moved.parquet")
    with pytest.raises(ResultsError, match="q2_0"):
        read_results(tmp_path / "moved.parquet", grid=True)


def test_only_a_failed_connection_is_an_unreachable_scheduler(smoke_dict, tmp_path, monkeypatch):
    """The client's OSError at connect time becomes SchedulerUnreachable (the CLI's
    one-line refusal); an OSError raised while the sweep runs on the cluster passes
    as itself, not as a wrong address."""
    distributed = pytest.importorskip("distributed")
    from pipeline.study import sweep

    config = config_from_dict(
        {
            **smoke_dict,
            "run": {"backend": "dask", "scheduler": "tcp://127.0.0.1:8786"},
            "output": str(tmp_path / "s.parquet"),
        }
    )

    def refused(address, timeout):
        raise OSError(f"Timed out trying to connect to {address} after {timeout} s")

    monkeypatch.setattr(distributed, "Client", refused)
    with pytest.raises(sweep.SchedulerUnreachable, match="Timed out") as caught:
        with sweep._backend(config, 2):
            pass
    assert caught.value.address == "tcp://127.0.0.1:8786"

    class Connected:
        def __init__(self, address, timeout):
            pass

        def close(self):
            pass

    monkeypatch.setattr(distributed, "Client", Connected)
    monkeypatch.setattr(sweep.joblib, "parallel_config", lambda **settings: contextlib.nullcontext())
    with pytest.raises(OSError) as caught:
        with sweep._backend(config, 2):
            raise ConnectionResetError("the scheduler went away mid-sweep")
    assert not isinstance(caught.value, sweep.SchedulerUnreachable)


def test_a_results_file_of_another_study_is_not_replaced(smoke_dict, tmp_path):
    """A config copied with its output line unchanged would replace the study it came
    from: refused before any work unless forced; the same study reruns over its file."""
    from pipeline.study.store import OutputPathError

    out = str(tmp_path / "shared.parquet")
    one_point = {"lam": {"values": [1.0]}, "mu": {"values": [2.0]}}  # stable: no cycle to shoot, fast
    first = config_from_dict({**smoke_dict, "grid": one_point, "study": "first", "output": out})
    run_sweep(first, progress=False)
    kept = read_results(out)[0]
    other = config_from_dict({**smoke_dict, "grid": one_point, "study": "other", "output": out})
    with pytest.raises(OutputPathError, match="holds the results of study 'first', not of this study 'other'"):
        run_sweep(other, progress=False)
    pd.testing.assert_frame_equal(read_results(out)[0], kept)
    run_sweep(first, progress=False)  # a rerun of the same study replaces its own file
    run_sweep(other, progress=False, force=True)
    assert read_results(out)[1]["study"] == "other"


def test_the_cache_index_names_the_sweep_file_so_its_cache_is_owned(smoke_dict, tmp_path, monkeypatch):
    """A sweep of a file outside configs/ (my/x.yaml) that never wrote its results
    (interrupted): its cache's index names the file, so `cache list` counts the cache
    as that file's and `cache clean` keeps it."""
    import yaml

    from pipeline.study import cachedir
    from pipeline.study.config import load_config

    mine = tmp_path / "my" / "x.yaml"
    mine.parent.mkdir()
    one_point = {"lam": {"values": [1.0]}, "mu": {"values": [2.0]}}  # stable: no cycle to shoot
    output = str(tmp_path / "results" / "x.parquet")
    mine.write_text(yaml.safe_dump({**smoke_dict, "grid": one_point, "output": output}))
    config = load_config(mine)
    run_sweep(config, progress=False)
    (tmp_path / "results" / "x.parquet").unlink()  # as if interrupted before the table was written
    assert cachedir.index_config(cache_directory(config)) == mine.resolve()
    monkeypatch.chdir(tmp_path)
    (entry,) = cachedir.list_caches(tmp_path / "results", [])
    assert not entry.stale and entry.owners == (str(mine.resolve()),)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # whatever the working directory (the reviewer's case)
    (entry,) = cachedir.list_caches(tmp_path / "results", [])
    assert not entry.stale
    # Edited (another t_end: another cache), the file no longer owns the old cache.
    mine.write_text(yaml.safe_dump({**smoke_dict, "grid": one_point, "output": output, "solver": {"t_end": 150}}))
    (entry,) = cachedir.list_caches(tmp_path / "results", [])
    assert entry.stale


def _stable_grid(tmp_path, name: str, chunk_size: int) -> dict:
    """Four stable points (short runs: their labels do not matter here), numpy, sequential."""
    return {
        "study": "stream",
        "grid": {"lam": {"values": [0.5, 1.0]}, "mu": {"values": [1.0, 2.0]}},
        "solver": {"t_end": 200, "engine": "numpy"},
        "run": {"chunk_size": chunk_size, "n_jobs": 1, "backend": "sequential"},
        "output": str(tmp_path / f"{name}.parquet"),
    }


def test_rows_are_written_while_later_chunks_compute(tmp_path, monkeypatch):
    """A chunk's rows go to the results file as soon as it and every chunk before it
    are stored (not after the last chunk): when chunk k is stored, the k before it
    are written, in grid order; each computed chunk's timing lies within the sweep's
    span, and a resumed sweep times only the chunks it computes (same table, read
    back only when asked for with frame=False).
    Chunk sizes and workers: ``test_same_numbers_whatever_n_jobs_and_chunk_size``."""
    from pipeline.study import sweep

    written: list[int] = []
    original = sweep.ResultsWriter.write

    def counting(self, table):
        written.append(table.num_rows)
        return original(self, table)

    monkeypatch.setattr(sweep.ResultsWriter, "write", counting)
    at_chunk: list[int] = []
    config = config_from_dict(_stable_grid(tmp_path, "stream", 1))
    outcome = run_sweep(config, progress=False, on_chunk=lambda chunk: at_chunk.append(len(written)))
    assert at_chunk == [0, 1, 2, 3] and written == [1, 1, 1, 1]
    began, ended = outcome.clock_span
    assert len(outcome.chunk_timings) == 4
    assert all(began <= t.start <= t.stop <= ended for t in outcome.chunk_timings)
    sorted(cache_directory(config).glob("*.chunk"))[2].unlink()
    resumed = run_sweep(config, progress=False, frame=False)  # (before another cache could lend its rows)
    assert [t.name for t in resumed.chunk_timings] == ["chunk-0000000002-0000000003"]
    assert not resumed._frame  # frame=False: read when asked for (below)
    assert list(outcome.frame["point"]) == [0, 1, 2, 3]
    pd.testing.assert_frame_equal(resumed.frame, outcome.frame)
