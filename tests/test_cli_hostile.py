"""A hostile tester's inputs (session 2026-12-15): each is one line on stderr, exit
status 2, no traceback, checked before any work and nothing written."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from pipeline.cli import main
from pipeline.study.config import (
    MAX_POINTS,
    MAX_REFINE_LEVELS,
    ConfigError,
    RefineConfig,
    config_from_dict,
    refine_level_limit,
)

ROOT = Path(__file__).resolve().parents[1]


def tiny(tmp_path: Path, **sections) -> dict:
    """A 3 x 3 lam x mu sweep of short numpy runs, written nowhere yet."""
    data = {
        "study": "hostile",
        "grid": {"lam": {"values": [1.0, 1.1, 1.2]}, "mu": {"values": [0.5, 0.75, 1.0]}},
        "solver": {"t_end": 20, "engine": "numpy"},
        "run": {"chunk_size": 4, "backend": "sequential"},
        "output": str(tmp_path / "out" / "t.parquet"),
    }
    data.update(sections)
    return data


def write_yaml(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


def one_line(err: str) -> str:
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


# --- 1. refine.levels --------------------------------------------------------------


def test_refine_level_limit_is_where_the_first_lattice_is_the_corners():
    from pipeline.study.refine import lattice

    # 2^K >= num - 1 of the longer axis; at least 1
    assert [refine_level_limit((n, 2)) for n in (2, 3, 4, 5, 9, 17, 18)] == [1, 1, 2, 2, 3, 4, 5]
    for n in (5, 9, 17, 18, 100):
        limit = refine_level_limit((n, 3))
        assert list(lattice(n, 2**limit)) == [0, n - 1] and len(lattice(n, 2 ** (limit - 1))) > 2
    # the longest axis MAX_POINTS allows beside a second one of 2 points
    assert MAX_REFINE_LEVELS == refine_level_limit((MAX_POINTS // 2, 2)) == 24


@pytest.mark.parametrize("levels", [25, 62, 63, 64, 2**70])
def test_refine_levels_beyond_any_grid_are_refused(tmp_path, levels):
    with pytest.raises(ConfigError) as caught:
        config_from_dict(tiny(tmp_path, refine={"levels": levels}))
    message = str(caught.value)
    assert "refine.levels" in message and f"allowed: 0, or an integer from 1 to {MAX_REFINE_LEVELS}" in message
    assert "\n" not in message and len(message) < 300


@pytest.mark.parametrize("levels", [2, 5, MAX_REFINE_LEVELS])
def test_refine_levels_beyond_this_grid_are_accepted_and_clamped(tmp_path, levels):
    """More levels than a 3 x 3 grid can use only repeat its corners: accepted (a
    results file of an earlier version may store such a config), clamped where the
    lattice is made."""
    assert config_from_dict(tiny(tmp_path, refine={"levels": levels})).refine.levels == levels


def test_refine_levels_63_on_the_command_line_and_the_api(tmp_path, capsys):
    import pipeline

    path = write_yaml(tmp_path / "r.yaml", tiny(tmp_path, refine={"levels": 63}))
    assert main(["sweep", str(path)]) == 2
    err = one_line(capsys.readouterr().err)
    assert f"{path}: refine.levels: 63" in err and f"allowed: 0, or an integer from 1 to {MAX_REFINE_LEVELS}" in err
    with pytest.raises(ConfigError, match="refine.levels"):
        pipeline.sweep(tiny(tmp_path, refine={"levels": 1}), levels=63)
    assert not (tmp_path / "out").exists()


class _Runner:
    """A ChunkRunner stand-in: labels point 0 stable and every other flutter (so the
    corners of a 3 x 3 grid disagree and the cell is refined), records what it ran."""

    def __init__(self) -> None:
        self.ran: list[tuple[str, list[int]]] = []
        self.bar = self
        self.inferred = 0

    def update(self, n: int) -> None:
        self.inferred += n

    def run(self, chunks):
        import pandas as pd

        points = [int(p) for chunk in chunks for p in chunk.points]
        self.ran += [(chunk.name, [int(p) for p in chunk.points]) for chunk in chunks]
        labels = pd.Categorical(["stable" if p == 0 else "flutter" for p in points], categories=["stable", "flutter"])
        return pd.DataFrame({"point": points, "label": labels})


@pytest.mark.parametrize("levels", [2, 24, 63, 64, 2**70])
def test_refined_frame_clamps_levels_the_config_would_refuse(tmp_path, levels):
    """RefineConfig(levels=63) bypasses the config: refine.py used to overflow
    np.ravel_multi_index (TypeError); it runs what the grid's limit (1 here) runs."""
    from pipeline.study.refine import refined_frame

    config = config_from_dict(tiny(tmp_path, refine={"levels": 1}))
    limit, beyond = _Runner(), _Runner()
    expected = refined_frame(config, limit)
    frame = refined_frame(replace(config, refine=RefineConfig(levels=levels)), beyond)
    assert beyond.ran == limit.ran and frame.equals(expected)
    assert [points for _, points in limit.ran] == [[0, 2, 6, 8], [1, 3, 4, 5], [7]]  # corners, then the rest


@pytest.mark.slow  # two real 9-point sweeps, ~2.5 s
def test_a_hand_built_refine_config_beyond_the_limit_runs_as_the_limit(tmp_path):
    """RefineConfig(levels=63) bypasses the config; refine.py clamps it instead of
    overflowing np.ravel_multi_index (the old TypeError), with the same table."""
    from pipeline.study.sweep import run_sweep

    config = config_from_dict(tiny(tmp_path, refine={"levels": 1}))
    limit = run_sweep(config, progress=False).frame
    beyond = run_sweep(replace(config, refine=RefineConfig(levels=63)), progress=False).frame
    assert beyond.equals(limit) and limit["inferred"].any()


# --- 2. basins: a chunk cache that cannot be made -----------------------------------


def test_basins_whose_cache_folder_is_a_file(tmp_path, capsys):
    folder = tmp_path / "cf"
    folder.mkdir()
    (folder / ".cache").write_text("a sentinel, not a folder\n")
    data = {
        "study": "hb",
        "grid": {"lam": {"values": [1.0, 2.0]}},
        "parameters": {"mu": 0.5},
        "solver": {"t_end": 20, "engine": "numpy"},
        "run": {"backend": "sequential"},
        "basins": {"samples": 2, "seed": 1, "box": {"q1_0": [-0.1, 0.1]}},
        "output": str(tmp_path / "unused.parquet"),
    }
    path = write_yaml(tmp_path / "b.yaml", data)
    assert main(["basins", str(path), "--out", str(folder / "b.parquet")]) == 2
    err = one_line(capsys.readouterr().err)
    assert err.startswith("pipeline basins: error: ") and "cannot make its chunk cache" in err
    assert sorted(p.name for p in folder.iterdir()) == [".cache"]
    assert (folder / ".cache").read_text() == "a sentinel, not a folder\n"


# --- 3. run.scheduler / --scheduler -------------------------------------------------

GOOD_ADDRESSES = ["tcp://127.0.0.1:8786", "127.0.0.1:8786", "tls://sched.example.org:8786", "tcp://[::1]:8786"]


@pytest.mark.parametrize(
    "address",
    ["notanaddress", "tcp://host", "tcp://:8786", "tcp://h:0", "tcp://h:99999", "http://h:1", "inproc://x:1",
     "tcp://h:1/x", "tcp://h h:1"],
)  # fmt: skip
def test_scheduler_addresses_dask_cannot_use_are_refused(tmp_path, address):
    with pytest.raises(ConfigError) as caught:
        config_from_dict(tiny(tmp_path, run={"backend": "dask", "scheduler": address}))
    message = str(caught.value)
    assert "run.scheduler" in message and "allowed: a dask scheduler address SCHEME://HOST:PORT" in message
    assert "\n" not in message


@pytest.mark.parametrize("address", GOOD_ADDRESSES)
def test_scheduler_addresses_dask_parses_are_accepted(tmp_path, address):
    config = config_from_dict(tiny(tmp_path, run={"backend": "dask", "scheduler": f" {address} "}))
    assert config.run.scheduler == address
    if importlib.util.find_spec("distributed") is not None:  # the validation agrees with the client's parser
        from distributed.comm.addressing import parse_address, parse_host_port

        scheme, location = parse_address(address)
        assert scheme in ("tcp", "tls") and parse_host_port(location)[1] == 8786


def test_a_bad_scheduler_is_refused_even_when_every_chunk_is_cached(tmp_path, capsys):
    path = write_yaml(tmp_path / "s.yaml", tiny(tmp_path))
    for flags in ([], ["--force"]):
        assert main(["sweep", str(path), "--backend", "dask", "--scheduler", "notanaddress", *flags]) == 2
        err = one_line(capsys.readouterr().err)
        assert "run.scheduler: not a scheduler address: 'notanaddress'" in err
    assert not (tmp_path / "out").exists()


def test_an_unreachable_scheduler_is_one_line(tmp_path, capsys, monkeypatch):
    pytest.importorskip("distributed")
    from pipeline.study import sweep

    path = write_yaml(tmp_path / "s.yaml", tiny(tmp_path))
    monkeypatch.setattr(sweep, "SCHEDULER_CONNECT_TIMEOUT", 0.2)  # 10 s in use
    code = main(["sweep", str(path), "--backend", "dask", "--scheduler", "tcp://127.0.0.1:1", "--quiet"])
    assert code == 2
    err = one_line(capsys.readouterr().err)
    assert err.startswith("pipeline sweep: error: --scheduler / run.scheduler tcp://127.0.0.1:1: cannot reach")
    assert not (tmp_path / "out" / "t.parquet").exists()


def test_backend_dask_without_distributed_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed raises ImportError
    path = write_yaml(tmp_path / "s.yaml", tiny(tmp_path))
    assert main(["sweep", str(path), "--backend", "dask"]) == 2
    err = one_line(capsys.readouterr().err)
    assert "run.backend dask: the distributed package is not installed" in err
    assert not (tmp_path / "out").exists()


# --- 4. SOURCE_DATE_EPOCH -----------------------------------------------------------


@pytest.mark.parametrize("value", ["abc", "", " ", "1e10", "-1", "1.5", "253402300800", "9" * 5000, "\uff11\uff12"])
def test_a_bad_source_date_epoch_is_refused_first(monkeypatch, capsys, value):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", value)
    assert main(["--version"]) == 2  # before the parser (and anything that imports scipy)
    err = one_line(capsys.readouterr().err)
    assert err.startswith("pipeline: error: environment: SOURCE_DATE_EPOCH=")
    assert "allowed: unset, or a whole number of seconds since 1970-01-01 UTC from 0 to 253402300799" in err
    assert len(err) < 300


@pytest.mark.parametrize(("value", "seconds"), [("0", 0), (" 86400 ", 86400), ("253402300799", 253402300799)])
def test_a_good_source_date_epoch_pins_the_time(monkeypatch, value, seconds):
    from pipeline.study.store import pinned_epoch, provenance

    monkeypatch.setenv("SOURCE_DATE_EPOCH", value)
    assert pinned_epoch() == seconds
    if seconds == 86400:
        assert provenance({})["computed_at"] == "1970-01-02T00:00:00Z"
    monkeypatch.delenv("SOURCE_DATE_EPOCH")
    assert pinned_epoch() is None


def test_source_date_epoch_abc_in_a_fresh_process(tmp_path):
    """The tester's case: numpy.f2py (imported by scipy) used to fail on it first."""
    path = write_yaml(tmp_path / "s.yaml", tiny(tmp_path))
    env = {**os.environ, "SOURCE_DATE_EPOCH": "abc"}
    done = subprocess.run([sys.executable, "-m", "pipeline", "sweep", str(path), "--force"],
                          capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)  # fmt: skip
    assert done.returncode == 2 and "SOURCE_DATE_EPOCH='abc'" in one_line(done.stderr)
    assert not (tmp_path / "out").exists()


# --- 5. bench --out -----------------------------------------------------------------


def _no_benchmarks(monkeypatch):
    import pipeline.bench

    def refuse(*args, **kwargs):
        raise AssertionError("the benchmarks ran before --out was checked")

    monkeypatch.setattr(pipeline.bench, "run_benchmarks", refuse)


def test_bench_out_is_checked_before_the_benchmarks(tmp_path, monkeypatch, capsys):
    _no_benchmarks(monkeypatch)
    foreign = tmp_path / "notes.json"
    foreign.write_text("not json, someone's notes\n")
    (tmp_path / "file").write_text("x")
    cases = {
        str(tmp_path): "must end in .json",
        str(tmp_path / "d.json"): "is a directory",
        str(foreign): "exists and is not an earlier metrics file",
        str(tmp_path / "file" / "b.json"): "is a file",
        str(tmp_path / "b.txt"): "must end in .json",
    }
    (tmp_path / "d.json").mkdir()
    for out, why in cases.items():
        assert main(["bench", "--quick", "--out", out]) == 2, out
        err = one_line(capsys.readouterr().err)
        assert err.startswith(f"pipeline bench: error: command line: --out {out}") and why in err, err
    assert foreign.read_text() == "not json, someone's notes\n"


def test_bench_out_in_a_new_folder_is_written(tmp_path, monkeypatch, capsys):
    import pipeline.bench

    monkeypatch.setattr(pipeline.bench, "run_benchmarks", lambda quick=False: {"made": "up"})
    out = tmp_path / "new" / "b.json"
    assert main(["bench", "--quick", "--json", "--out", str(out)]) == 0
    assert out.read_text() == '{\n  "made": "up"\n}\n'


# --- 6. verify beck --figure --------------------------------------------------------


def test_verify_figure_folder_is_checked_before_any_work(tmp_path, monkeypatch, capsys):
    import pipeline.study.verify

    def refuse(*args, **kwargs):
        raise AssertionError("verify beck ran before --figure was checked")

    monkeypatch.setattr(pipeline.study.verify, "beck", refuse)
    (tmp_path / "file").write_text("x")
    figures = [str(tmp_path / "file" / "x.png")]
    if Path("/proc/self").is_dir():  # root's access() says yes to /proc; making a file there says no
        figures.append("/proc/x/x.png")
    for figure in figures:
        out = tmp_path / "beck.json"
        assert main(["verify", "beck", "--no-simulation", "--figure", figure, "--out", str(out)]) == 2
        err = one_line(capsys.readouterr().err)
        assert err.startswith(f"pipeline verify: error: command line: --figure {figure}")
        assert "allowed: a .png, .svg or .pdf file in a folder that can be written" in err
        assert not out.exists()


def test_the_write_check_leaves_nothing_behind(tmp_path):
    from pipeline.study.store import check_folder, check_output

    check_output(tmp_path / "a" / "r.parquet", "results")
    check_folder(tmp_path / "b")
    assert list(tmp_path.iterdir()) == []


def test_the_api_refuses_a_bad_source_date_epoch_first(monkeypatch, tmp_path):
    """pipeline.sweep and pipeline.simulate check SOURCE_DATE_EPOCH before any work
    (a one-line SourceDateEpochError, a ValueError), as the command line does."""
    import pipeline
    from pipeline.study.store import SourceDateEpochError

    monkeypatch.setenv("SOURCE_DATE_EPOCH", "abc")
    with pytest.raises(SourceDateEpochError, match="SOURCE_DATE_EPOCH='abc'"):
        pipeline.sweep(tiny(tmp_path), in_memory=True)
    with pytest.raises(SourceDateEpochError, match="allowed: unset"):
        pipeline.simulate("ziegler", lam=1.0)
