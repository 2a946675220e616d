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


# --- 7. outputs that are not ours: plot --out, simulate --out, basins --figure ------
def _figure(path: Path, ours: bool) -> Path:
    """A one-line plot at ``path``: saved as this package saves figures (``ours``), or
    as anyone saves a figure with matplotlib."""
    from matplotlib.figure import Figure

    from pipeline.report.plots import save_figure

    figure = Figure(figsize=(1, 1))
    figure.add_subplot().plot([0, 1])
    if ours:
        return save_figure(figure, path)
    figure.savefig(path)
    return path


def test_figures_this_package_saved_are_ours_other_files_are_not(tmp_path):
    """Ours: the creator entry of every figure the package saves; a figure of one's own
    made with matplotlib is not (the reviewer's thesis.png was replaced without --force)."""
    from pipeline.study.figure_files import is_our_figure

    for suffix in ("png", "svg", "pdf"):
        assert is_our_figure(_figure(tmp_path / f"m.{suffix}", ours=True)), suffix
        assert not is_our_figure(_figure(tmp_path / f"thesis.{suffix}", ours=False)), suffix
    (tmp_path / "notes.png").write_text("someone's notes\n")
    (tmp_path / "other.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 100)  # a PNG, not ours
    (tmp_path / "m.png").rename(tmp_path / "renamed.svg")  # ours, but not the format its name says
    for name in ("notes.png", "other.png", "renamed.svg", "missing.png"):
        assert not is_our_figure(tmp_path / name), name


def test_a_trajectory_simulate_wrote_is_ours(tmp_path):
    import pandas as pd

    from pipeline.study.figure_files import is_our_trajectory
    from pipeline.study.single import _trajectory_parquet

    ours = tmp_path / "t.parquet"
    ours.write_bytes(_trajectory_parquet(pd.DataFrame({"t": [0.0], "q1": [0.01]}), {"label": "stable"}))
    plain = tmp_path / "plain.parquet"
    pd.DataFrame({"t": [0.0]}).to_parquet(plain)
    (tmp_path / "text.parquet").write_text("x")
    assert is_our_trajectory(ours)
    assert not any(is_our_trajectory(tmp_path / n) for n in ("plain.parquet", "text.parquet", "none.parquet"))


def test_plot_out_does_not_replace_a_foreign_file_without_force(tmp_path, capsys, monkeypatch):
    from test_export import basins_file

    import pipeline.study.basins_file
    from pipeline.study.figure_files import check_replaceable

    results = basins_file(tmp_path)
    sentinel = tmp_path / "chart.svg"
    sentinel.write_text("someone's drawing\n")
    read = pipeline.study.basins_file.read_basins_table
    monkeypatch.setattr(pipeline.study.basins_file, "read_basins_table", lambda *a: pytest.fail("read before --out"))
    assert main(["plot", str(results), "--out", str(sentinel)]) == 2
    err = one_line(capsys.readouterr().err)
    assert err.startswith(f"pipeline plot: error: command line: --out {sentinel}: exists and is not an earlier figure")
    assert "(--force replaces it)" in err and sentinel.read_text() == "someone's drawing\n"
    assert main(["plot", str(results), "--out", str(tmp_path / "notes.txt")]) == 2
    assert "allowed: a .png, .svg or .pdf file" in one_line(capsys.readouterr().err)
    monkeypatch.setattr(pipeline.study.basins_file, "read_basins_table", read)
    assert main(["plot", str(results), "--out", str(sentinel), "--force"]) == 0  # one chart drawn (~1 s)
    assert sentinel.read_bytes().startswith(b"<?xml")
    assert check_replaceable(sentinel, "figure") == sentinel  # now our own earlier figure: replaced without --force
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.parquet", "chart.svg"]


def test_plot_figures_dir_does_not_replace_a_foreign_chart(tmp_path, capsys):
    from test_export import basins_file

    results = basins_file(tmp_path)
    figures = tmp_path / "fig"
    figures.mkdir()
    (figures / "b-basins.png").write_text("keep me")
    assert main(["plot", str(results), "--figures-dir", str(figures)]) == 2
    err = one_line(capsys.readouterr().err)
    assert f"--figures-dir {figures / 'b-basins.png'}: exists and is not an earlier figure" in err
    assert [p.name for p in figures.iterdir()] == ["b-basins.png"]
    assert (figures / "b-basins.png").read_text() == "keep me"


def test_simulate_does_not_replace_a_foreign_file_at_the_points_names(tmp_path, capsys, monkeypatch):
    import pipeline.study.single

    monkeypatch.setattr(pipeline.study.single, "simulate_point", lambda *a, **k: pytest.fail("ran before --out"))
    for name in ("ziegler-cubic_lam4_mu2.png", "ziegler-cubic_lam4_mu2.parquet"):
        folder = tmp_path / name.split(".")[1]
        folder.mkdir()
        (folder / name).write_text("keep me")
        assert main(["simulate", "--lam", "4", "--mu", "2", "--out", str(folder)]) == 2
        err = one_line(capsys.readouterr().err)
        assert err.startswith(f"pipeline simulate: error: command line: --out {folder / name}: exists and is not")
        assert "(--force replaces it)" in err
        assert [p.name for p in folder.iterdir()] == [name] and (folder / name).read_text() == "keep me"


def test_basins_figure_does_not_replace_a_foreign_file(tmp_path, capsys, monkeypatch):
    import pipeline.study.basins

    monkeypatch.setattr(pipeline.study.basins, "basins_study", lambda *a, **k: pytest.fail("ran before --figure"))
    data = {"study": "hb", "grid": {"lam": {"values": [1.0, 2.0]}}, "solver": {"t_end": 20, "engine": "numpy"},
            "basins": {"samples": 2, "seed": 1, "box": {"q1_0": [-0.1, 0.1]}},
            "output": str(tmp_path / "out" / "b.parquet")}  # fmt: skip
    path = write_yaml(tmp_path / "b.yaml", data)
    sentinel = tmp_path / "f.png"
    sentinel.write_text("keep me")
    assert main(["basins", str(path), "--figure", str(sentinel)]) == 2
    err = one_line(capsys.readouterr().err)
    assert f"--figure {sentinel}: exists and is not an earlier figure" in err and "--force replaces it" in err
    assert sentinel.read_text() == "keep me" and not (tmp_path / "out").exists()


# --- 8. sweep files: a basins section, quoted numbers, null keys, --set of a top-level key
@pytest.mark.parametrize(
    ("sections", "needles"),
    [({"basins": {"samples": 2, "seed": 1, "box": {"q1_0": [-0.1, 0.1]}}},
      ("basins: a basins: section belongs to `pipeline basins` configs", "run this one with `pipeline basins")),
     ({"solver": {"t_end": "1500", "engine": "numpy"}}, ("solver.t_end: must be a number, not a string",)),
     ({"grid": {"lam": {"start": 1, "stop": 2, "num": "50"}}}, ("grid.lam.num: must be an integer, not a string",)),
     ({"output": None}, ("output: is null (empty)", "allowed: a non-empty path string")),
     ({"parameters": None}, ("parameters: is null (empty)", "allowed: a mapping of parameter names")),
     ({"run": None}, ("run: is null (empty)", "allowed: a mapping with keys chunk_size")),
     ({"grid": None}, ("grid: no grid axes given", "allowed: a mapping of axis names"))],
)  # fmt: skip
def test_sweep_files_the_sweep_would_misread_are_refused(tmp_path, capsys, monkeypatch, sections, needles):
    monkeypatch.chdir(tmp_path)  # output: null used to write results/<file stem>.parquet here
    path = write_yaml(tmp_path / "output_null.yaml", tiny(tmp_path, **sections))
    assert main(["sweep", str(path), "--quiet"]) == 2
    err = one_line(capsys.readouterr().err)
    assert err.startswith(f"pipeline: error: {path}: ")
    for needle in needles:
        assert needle in err, (needle, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["output_null.yaml"]


def test_set_takes_top_level_keys_and_names_them_when_a_name_is_unknown(tmp_path, capsys):
    from pipeline.cli import build_parser, sweep_overrides

    given = ["output=r.parquet", "study=s", "t_end=1e2", "mu=0.3", "solver={dt: 0.1}"]
    args = build_parser().parse_args(["sweep", "x.yaml", *(part for text in given for part in ("--set", text))])
    overrides = {k: v for k, v in sweep_overrides(args).items() if v is not None}
    assert overrides == {"output": "r.parquet", "study": "s", "solver.t_end": 100.0, "parameters.mu": 0.3,
                         "solver": {"dt": 0.1}}  # fmt: skip
    foreign = tmp_path / "foreign.parquet"
    foreign.write_text("keep me")
    path = write_yaml(tmp_path / "s.yaml", tiny(tmp_path))
    assert main(["sweep", str(path), "--set", f"output={foreign}"]) == 2  # the output, not a parameter
    assert "exists and is not an earlier results file" in one_line(capsys.readouterr().err)
    assert main(["sweep", str(path), "--set", "outptu=x.parquet"]) == 2
    err = one_line(capsys.readouterr().err)
    assert "parameters.outptu: unknown key" in err and "or a top-level key (study, description, model" in err
    assert main(["sweep", str(path), "--set", "t_end='5'"]) == 2
    assert "solver.t_end: must be a number, not a string" in one_line(capsys.readouterr().err)
    assert foreign.read_text() == "keep me" and not (tmp_path / "out").exists()


# --- 9. one-line refusals of the command line itself ---------------------------------
@pytest.mark.parametrize(
    ("argv", "needles"),
    [(["plot", "{r}", "--at", "lam=abc"], ("command line: --at lam=abc: 'abc' is not a number",
                                           "allowed: NAME=NUMBER")),
     (["simulate", "--lam", "nan"], ("command line: --lam: must be finite", "allowed:")),
     (["simulate", "--t-end", "-1"], ("command line: --t-end: must be > 0",)),
     (["simulate", "--q0", "9"], ("command line: --q0 / --set q1_0: must be <= 3.14159",)),
     (["simulate", "--dt", "abc"], ("command line: --dt 'abc'; allowed: auto, or a step in seconds",)),
     (["sweep", "{s}", "--dt", "abc"], ("command line: --dt 'abc'; allowed: auto",)),
     (["boundary", "--model", "chain", "--n-links", "2", "3", "2"], ("--n-links 2 3 2: 2 given twice",
                                                                      "allowed: each number of links once")),
     (["plot"], ("required: results", "allowed: the arguments in `pipeline plot --help`")),
     (["boundary", "--n-links", "x"], ("invalid int value: 'x'", "allowed: an integer")),
     (["simulate", "--mu", "abc"], ("invalid float value: 'abc'", "allowed: a number")),
     (["export", "{r}", "--to", "xml"], ("invalid choice: 'xml'; allowed: netcdf, csv",)),
     (["simulate", "--engine", "cuda"], ("argument --engine: invalid choice: 'cuda'; allowed: auto, numpy, numba",)),
     (["info", "{loop}"], ("{loop}: a symbolic link loop (it never reaches a file)", "allowed: a results .parquet")),
     (["cache", "list", "--config", "{loop}"], ("--config {loop}: a symbolic link loop",)),
     (["plot", "{dangling}"], ("{dangling}: a symbolic link to gone.parquet, which does not exist",)),
     (["info", "{foreign}"], ("{foreign}: not a readable Parquet file",
                              "allowed: a results .parquet file written by `pipeline sweep`")),
     (["info", "{cut}"], ("{cut}: ", "allowed: a results .parquet file")),
     (["plot", "{plain}"], ("{plain}: not a pipeline results file", "allowed: a results .parquet file"))],
)  # fmt: skip
def test_command_line_mistakes_are_one_line_with_what_is_allowed(tmp_path, capsys, monkeypatch, argv, needles):
    import pandas as pd
    from test_export import basins_file

    monkeypatch.chdir(tmp_path)
    results = basins_file(tmp_path)
    (tmp_path / "foreign.parquet").write_text("someone's notes\n")
    (tmp_path / "cut.parquet").write_bytes(results.read_bytes()[:200])  # a truncated results file
    pd.DataFrame({"a": [1.0]}).to_parquet(tmp_path / "plain.parquet")
    (tmp_path / "loop.parquet").symlink_to("loop2.parquet")
    (tmp_path / "loop2.parquet").symlink_to("loop.parquet")
    (tmp_path / "dangling.parquet").symlink_to("gone.parquet")
    names = {"r": str(results), "s": str(write_yaml(tmp_path / "s.yaml", tiny(tmp_path)))}
    names.update({key: str(tmp_path / f"{key}.parquet") for key in ("foreign", "cut", "plain", "loop", "dangling")})
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main([part.format(**names) for part in argv]) == 2
    err = one_line(capsys.readouterr().err)
    assert err.startswith("pipeline")
    for needle in needles:
        assert needle.format(**names) in err, (needle, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_simulate_options_behind_config_keys():
    from pipeline.cli import simulate_option

    assert simulate_option("grid.lam.values[0]") == "--lam"
    assert simulate_option("parameters.tip_mass") == "--tip-mass"
    assert simulate_option("parameters.output") == "--set output"  # no flag: it came from --set
    assert simulate_option("initial.v2_0") == "--v0 / --set v2_0"
    assert simulate_option("solver.escape_radius") == "--escape-radius"
    assert simulate_option("model.n_links") == "--n-links"
    assert simulate_option("classifier.growth_tol") == "classifier.growth_tol"  # no option sets it


def test_pfluger_figures_do_not_replace_foreign_files(tmp_path, capsys, monkeypatch):
    import pipeline.report.pfluger_charts

    monkeypatch.setattr(pipeline.report.pfluger_charts, "write_figures", lambda *a: pytest.fail("drew before check"))
    (tmp_path / "umbrella.png").write_text("keep me")
    assert main(["pfluger", "figures", "--figures-dir", str(tmp_path)]) == 2
    err = one_line(capsys.readouterr().err)
    assert f"--figures-dir {tmp_path / 'umbrella.png'}: exists and is not an earlier figure" in err
    assert [p.name for p in tmp_path.iterdir()] == ["umbrella.png"]
    assert (tmp_path / "umbrella.png").read_text() == "keep me"
    assert main(["pfluger", "curve", "--force"]) == 2
    assert "--force: not used by `pfluger curve`; allowed with: figures" in one_line(capsys.readouterr().err)


# --- 10. study-overwrite protection by the sweep file, not the study name ---------------
def test_a_copied_sweep_file_does_not_replace_the_originals_results(tmp_path, capsys):
    """A copy of a sweep file that keeps its study: and output: lines is another
    sweep: its results would replace the original's; refused (naming the file, the
    other source and --force) before any work. The original, also edited, reruns over
    its own file."""
    one_point = {"lam": {"values": [1.0]}, "mu": {"values": [2.0]}}  # stable: no cycle to shoot, fast
    solver = {"t_end": 200, "engine": "numpy"}  # long enough to decay: stable at once
    original = write_yaml(tmp_path / "orig.yaml", tiny(tmp_path, grid=one_point, solver=solver))
    copy = tmp_path / "copy.yaml"
    copy.write_bytes(original.read_bytes())
    out = tmp_path / "out" / "t.parquet"
    assert main(["sweep", str(original), "--quiet"]) == 0
    written = out.read_bytes()
    capsys.readouterr()
    assert main(["sweep", str(copy), "--quiet"]) == 2
    err = one_line(capsys.readouterr().err)
    for needle in (str(out), f"from {original.resolve()}", f"not of this sweep file {copy.resolve()}",
                   "--force replaces it"):  # fmt: skip
        assert needle in err, (needle, err)
    assert out.read_bytes() == written
    write_yaml(original, tiny(tmp_path, grid=one_point, solver={**solver, "t_end": 210}))  # edited
    assert main(["sweep", str(original), "--quiet"]) == 0
    assert out.read_bytes() != written  # (--force: store's test_a_results_file_is_replaced_only_by_...)


def test_an_override_error_names_the_override_not_the_file(tmp_path, capsys):
    """The file is not at fault when a --set or flag value is bad: the line names the
    command line's words as given (not the parsed value) and never the file."""
    path = write_yaml(tmp_path / "tiny.yaml", tiny(tmp_path))
    cases = [
        (["--set", "study=a b"], "command line: --set study=a b: study: bad study name 'a b'"),
        (["--set", "t_end=-1e0"], "command line: --set t_end=-1e0: solver.t_end: must be > 0"),
        (["--set", "solver={dt: -1}"], "command line: --set solver={dt: -1}: solver.dt: must be > 0"),
        (["--t-end", "-5"], "command line: --t-end -5.0: solver.t_end: must be > 0"),
    ]
    for argv, start in cases:
        assert main(["sweep", str(path), "--quiet", *argv]) == 2
        err = one_line(capsys.readouterr().err)
        assert err.startswith(f"pipeline: error: {start}") and "tiny.yaml" not in err and "allowed: " in err, err
    write_yaml(path, tiny(tmp_path, study="a b"))  # the file's own mistake still names the file
    assert main(["sweep", str(path), "--quiet", "--set", "t_end=5"]) == 2
    assert one_line(capsys.readouterr().err).startswith(f"pipeline: error: {path}: study: bad study name")
    assert not (tmp_path / "out").exists()


def test_a_bare_set_name_that_is_also_a_parameter_of_the_model_is_refused(tmp_path, capsys, monkeypatch):
    """A model of one's own with a parameter named levels (also refine.levels): a bare
    --set levels=... would silently set the refinement; refused, asking for the full
    key. The full keys work; so does a bare shortcut the model does not shadow."""
    from pipeline.models import unregister_model

    source = (Path(__file__).parent / "models_example" / "pendulum.py").read_text()
    (tmp_path / "pendulum_levels.py").write_text(source.replace('"alpha"', '"levels"'))
    monkeypatch.syspath_prepend(str(tmp_path))
    data = tiny(tmp_path, model={"name": "pendulum", "variant": "exact", "module": "pendulum_levels"},
                grid={"lam": {"values": [0.5, 1.0]}})  # fmt: skip
    path = write_yaml(tmp_path / "p.yaml", data)
    try:
        assert main(["sweep", str(path), "--quiet", "--set", "levels=0.3"]) == 2
        err = one_line(capsys.readouterr().err)
        assert "command line: --set levels=0.3: levels is both refine.levels and a parameter of model pendulum" in err
        assert "allowed: the full key, --set parameters.levels=... or --set refine.levels=..." in err
        from pipeline.cli import build_parser, sweep_overrides

        args = build_parser().parse_args(["sweep", str(path), "--set", "parameters.levels=0.3", "--set", "t_end=5"])
        assert {k: v for k, v in sweep_overrides(args).items() if v is not None} == {
            "parameters.levels": 0.3, "solver.t_end": 5}  # fmt: skip
        from pipeline.cli import check_bare_names

        check_bare_names(args, sweep_overrides(args))  # t_end: no parameter of the model
    finally:
        unregister_model("pendulum")
    assert not (tmp_path / "out").exists()


def test_an_override_is_echoed_short_and_without_control_characters(tmp_path, capsys):
    """A 3,000-digit --set value or an ESC in it: the one-line error repeats at most
    SHOWN_WORDS characters of the words, control characters escaped (hostile 53: a
    6,234-byte line, a raw ESC colouring the terminal)."""
    from pipeline.cli import SHOWN_WORDS

    config = tmp_path / "s.yaml"
    config.write_text("study: s\ngrid:\n  lam: {values: [1.0]}\n")
    for value in ("c=1" + "0" * 3000, "study=a\x1b[31mred"):
        assert main(["sweep", str(config), "--set", value, "--out", str(tmp_path / "o.parquet")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "\x1b" not in err and len(err) < 3 * SHOWN_WORDS + 200


@pytest.mark.parametrize("name", ["period", "growth_rate", "dt", "label", "point"])
def test_a_model_parameter_named_like_a_results_column_is_refused(tmp_path, capsys, monkeypatch, name):
    """A model of one's own with a parameter named like a results column (period,
    growth_rate, dt; point, the first column, passed when clashes were told from the
    columns' descriptions): the column would hold the parameter on every row (hostile 53:
    the file read back fine); the sweep is refused in one line before any work."""
    from pipeline.models import unregister_model

    source = (Path(__file__).parent / "models_example" / "pendulum.py").read_text()
    (tmp_path / f"pendulum_{name}.py").write_text(source.replace('"alpha"', f'"{name}"'))
    monkeypatch.syspath_prepend(str(tmp_path))
    data = tiny(tmp_path, model={"name": "pendulum", "variant": "exact", "module": f"pendulum_{name}"},
                grid={"lam": {"values": [0.5, 1.0]}})  # fmt: skip
    path = write_yaml(tmp_path / "p.yaml", data)
    try:
        assert main(["sweep", str(path), "--quiet"]) == 2
        err = one_line(capsys.readouterr().err)
        assert f"names a parameter or initial value '{name}', a column of the results table" in err
    finally:
        unregister_model("pendulum")
    assert not list(tmp_path.glob("*.parquet"))
