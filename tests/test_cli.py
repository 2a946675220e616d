"""The command line: thin subcommands, one-line errors with exit status 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.cli import UsageError, main

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # > 1.5 s: the default run stays under 2 min on the 2-core machine
def test_simulate_json_summary_and_files(tmp_path, capsys):
    code = main(["simulate", "--lam", "4", "--mu", "2", "--t-end", "200", "--json", "--out", str(tmp_path)])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    for key in (
        "label",
        "amplitude_q1",
        "amplitude_q2",
        "growth_rate",
        "period",
        "escape_time",
        "decay_time",
        "linear_abscissa",
    ):
        assert key in summary
    assert summary["label"] == "limit_cycle" and summary["escape_time"] is None and summary["decay_time"] is None
    files = sorted(p.suffix for p in tmp_path.iterdir())
    assert files == [".parquet", ".png"]
    trajectory = pd.read_parquet(next(tmp_path.glob("*.parquet")))
    assert list(trajectory.columns) == ["t", "q1", "q2", "v1", "v2"]
    assert trajectory["q1"].iloc[0] == 0.01


def test_simulate_text_says_how_the_label_was_certified_with_units(tmp_path, capsys):
    """The paper's limit cycle (lam 4, mu 2): the text summary shows the certification
    (status, orbit period and amplitude, Floquet multiplier) and each value's unit."""
    code = main(["simulate", "--lam", "4", "--mu", "2", "--t-end", "200", "--out", str(tmp_path), "--engine", "numpy"])
    assert code == 0
    lines = {line.split()[0]: line.split()[1:] for line in capsys.readouterr().out.splitlines()[1:] if line.strip()}
    assert lines["certified"] == ["True"] and lines["cycle_status"] == ["converged"]
    assert lines["cycle_period"][1] == "s" and lines["cycle_amplitude"][1] == "rad" and len(lines["floquet_max"]) == 1
    assert lines["growth_rate"][1] == "1/s" and lines["amplitude_q2"][1] == "rad" and lines["engine"] == ["numpy"]
    assert float(lines["floquet_max"][0]) < 1


def test_boundary_json_is_the_flutter_load(capsys):
    assert main(["boundary", "--mu", "0", "0.1", "1", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    expected = [3.5 - np.sqrt(2)] + [41 / 28 + m**2 / 2 for m in (0.1, 1, 2)]
    np.testing.assert_allclose(out["lam_cr"], expected, rtol=1e-10)
    assert out["mu"] == [0.0, 0.1, 1.0, 2.0]


def test_boundary_limit_over_beta(capsys):
    assert main(["boundary", "--beta", "0.1", "1", "10", "--limit", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["beta"] == [0.1, 1.0, 10.0]
    assert out["lam_0"][1] == pytest.approx(41 / 28, rel=1e-9)


@pytest.mark.parametrize(
    ("argv", "links", "values"),
    [([], [2], {}), (["--limit"], [2], {"beta": 1.0, "limit": True}),
     (["--model", "chain", "--n-links", "2", "3", "--tip-mass", "0", "0.2", "--gamma", "0.1"], [2, 3],
      {"model": "chain", "tip_mass": [0.0, 0.2], "gamma": 0.1})],
)  # fmt: skip
def test_boundary_prints_the_librarys_table(argv, links, values, capsys):
    """The command prints pipeline.boundary's table (one block per N, n_links first),
    with the same defaults: no mu is mu = 0, the undamped column, in both."""
    import pipeline

    assert main(["boundary", *argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    tables = [pipeline.boundary(n_links=n, **values).assign(n_links=n) for n in links]
    expected = pd.concat(tables, ignore_index=True)
    assert list(out) == ["n_links", *(c for c in expected.columns if c != "n_links")]
    for column in expected.columns:
        assert out[column] == expected[column].tolist(), column


def test_boundary_help_says_the_limits_direction_once(capsys):
    with pytest.raises(SystemExit):
        main(["boundary", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert text.count("damping values give the direction") == 1


def test_hopf_prints_units(capsys):
    """omega in rad/s, l1 without a unit (its magnitude follows the time scale), the
    slope 1/s, the amplitude coefficients rad, the parameters their own."""
    assert main(["hopf", "--mu", "0.5"]) == 0
    lines = {line.split()[0]: line.split()[1:] for line in capsys.readouterr().out.splitlines()}
    assert lines["omega"][1] == "rad/s" and lines["l1"][1:] == [] and lines["growth_rate_slope"][1] == "1/s"
    assert lines["amplitude_q1_coeff"][1] == "rad" and lines["mu"][1] == "1/s" and lines["kappa"][1:] == []
    # omega^2 = 2/7 on the damped boundary (c = 1)
    assert float(lines["omega"][0]) == pytest.approx(np.sqrt(2 / 7), rel=1e-8)


@pytest.mark.slow
def test_sweep_runs_a_config_and_reports(tmp_path, capsys, smoke_dict):
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(smoke_dict))
    assert main(["sweep", str(path), "--quiet"]) == 0
    out = capsys.readouterr().out
    # The grid holds the paper's limit-cycle case (lam 4, mu 2).
    assert "runs/s" in out and "labels:" in out and "limit_cycle" in out
    assert (tmp_path / "tiny.parquet").exists()
    labels = out.split("labels:")[1]
    assert main(["sweep", str(path), "--quiet"]) == 0
    again = capsys.readouterr().out
    assert "nothing computed" in again and "from this study's cache" in again and "runs/s" not in again
    assert again.split("labels:")[1] == labels


@pytest.mark.parametrize(
    ("argv_tail", "needle"),
    [
        (["--n-jobs", "0"], "run.n_jobs"),
        (["--dt", "-1"], "solver.dt"),
        (["--backend", "spark"], "run.backend"),
    ],
)
def test_bad_overrides_are_one_line_errors_with_status_2(tmp_path, capsys, smoke_dict, argv_tail, needle):
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(smoke_dict))
    assert main(["sweep", str(path), *argv_tail]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and needle in err and "allowed" in err
    assert not (tmp_path / "tiny.parquet").exists()


def test_bad_config_file_names_file_key_and_allowed_values(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text("grid:\n  lam: {start: 1, stop: 2, nun: 3}\n")
    assert main(["sweep", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "bad.yaml" in err and "grid.lam" in err and "allowed" in err
    assert list(tmp_path.iterdir()) == [path]


def test_bad_flag_is_one_line(capsys):
    assert main(["simulate", "--model", "quartic"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "cubic" in err and "exact" in err


def test_negative_damping_on_the_command_line(capsys, tmp_path):
    assert main(["simulate", "--mu", "-1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "command line: --mu: " in err and ">= 0" in err  # the option, not the config key parameters.mu
    assert list(tmp_path.iterdir()) == []


def test_hopf_json(capsys):
    assert main(["hopf", "--mu", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in (
        "lam_cr",
        "omega",
        "l1",
        "type",
        "amplitude_q1_coeff",
        "amplitude_q2_coeff",
        "growth_rate_slope",
    ):
        assert key in out
    assert out["lam_cr"] == pytest.approx(41 / 28 + 0.125, rel=1e-9)
    assert out["omega"] == pytest.approx(np.sqrt(2 / 7), rel=1e-8)


def test_hopf_without_damping_is_a_usage_error(capsys):
    assert main(["hopf", "--mu", "0"]) == 2
    assert "\n" not in capsys.readouterr().err.strip()


# --- models on the command line ----------------------------------------------------------


def _parse(argv):
    from pipeline.cli import build_parser

    return build_parser().parse_args(argv)


def test_model_flags_and_the_legacy_variant_spelling():
    from pipeline.cli import model_section, point_inputs, sweep_overrides

    args = _parse(["simulate", "--model", "chain", "--n-links", "3", "--variant", "exact"])
    assert model_section(args, "simulate") == {"name": "chain", "variant": "exact", "n_links": 3}
    args = _parse(["simulate", "--model", "exact"])  # the old meaning of --model
    assert model_section(args, "simulate") == {"name": None, "variant": "exact", "n_links": None}
    args = _parse(["simulate", "--model", "chain", "--n-links", "3", "--q0", "0.1", "--set", "v3_0=0.05",
                   "--tip-mass", "0.5", "--set", "eta=1e-2"])  # fmt: skip
    section, parameters, initial = point_inputs(args)
    assert section == {"name": "chain", "variant": None, "n_links": 3}
    assert parameters == {"tip_mass": 0.5, "eta": 0.01}  # a plain 1e-2 is a number (YAML 1.2), as in a file
    assert initial == {"q1_0": 0.1, "q2_0": 0.1, "q3_0": 0.1, "v3_0": 0.05}
    with pytest.raises(UsageError, match="q3_0 given twice"):
        point_inputs(_parse(["simulate", "--model", "chain", "--q0", "0.1", "--set", "q3_0=0.05"]))
    args = _parse(["sweep", "x.yaml", "--model", "chain", "--set", "mu=0.3", "--set", "q3_0=0.1",
                   "--set", "solver.escape_radius=3", "--set", "grid.lam={values: [0.5, 1]}"])  # fmt: skip
    overrides = {k: v for k, v in sweep_overrides(args).items() if v is not None}
    assert overrides == {
        "model.name": "chain",
        "parameters.mu": 0.3,
        "initial.q3_0": 0.1,
        "solver.escape_radius": 3,
        "grid.lam": {"values": [0.5, 1]},
    }
    assert {k: v for k, v in sweep_overrides(_parse(["sweep", "x.yaml", "--model", "cubic"])).items() if v} == {
        "model.variant": "cubic"
    }


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (["simulate", "--model", "exact", "--variant", "cubic"], ("legacy spelling of --variant",)),
        (["simulate", "--eta", "0.1"], ("command line: --eta:", "a parameter of model chain", "allowed")),
        (["simulate", "--q0", "0.1", "0.2", "0.3"], ("--q0 takes 2 values",)),
        (["simulate", "--model", "chain", "--n-links", "41"], ("command line: --n-links:", "from 1 to 40")),
        (["simulate", "--set", "q3_0=0.1"], ("--set q3_0:", "model ziegler has 2 links")),
        (["simulate", "--set", "mu"], ("NAME=VALUE",)),
        (["simulate", "--variant", "quintic"], ("cubic", "exact")),
        (
            ["sweep", str(ROOT / "configs" / "smoke.yaml"), "--n-links", "3"],
            ("command line: --n-links 3: model.n_links:",),
        ),
    ],
)
def test_bad_model_input_is_one_line(capsys, tmp_path, argv, needles):
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err, err
    for needle in needles:
        assert needle in err, (needle, err)
    assert not (tmp_path / "out").exists()


@pytest.mark.slow  # > 1.5 s: the default run stays under 2 min on the 2-core machine
def test_simulate_a_chain_point(tmp_path, capsys):
    argv = ["simulate", "--model", "chain", "--n-links", "3", "--lam", "0.3", "--set", "q3_0=0.02",
            "--t-end", "60", "--t-max", "60", "--json", "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (summary["model_name"], summary["model"], summary["n_links"]) == ("chain", "cubic", 3)
    assert summary["q3_0"] == 0.02 and summary["q1_0"] == 0.01 and "amplitude_q3" in summary
    (parquet,) = tmp_path.glob("*.parquet")
    assert parquet.stem == "chain3-cubic_lam0.3_q3_0-0.02"
    trajectory = pd.read_parquet(parquet)
    assert list(trajectory.columns) == ["t", "q1", "q2", "q3", "v1", "v2", "v3"]
    assert trajectory["q3"].iloc[0] == 0.02


@pytest.mark.slow  # > 1.5 s: the default run stays under 2 min on the 2-core machine
def test_simulate_names_its_files_after_every_non_default_value(tmp_path, capsys):
    for q0 in (["0.01", "0.01"], ["0.02", "0.01"]):
        argv = ["simulate", "--lam", "1", "--q0", *q0, "--t-end", "20", "--t-max", "20", "--out", str(tmp_path)]
        assert main(argv) == 0
    capsys.readouterr()
    stems = sorted(p.stem for p in tmp_path.glob("*.parquet"))
    assert stems == ["ziegler-cubic_lam1", "ziegler-cubic_lam1_q1_0-0.02"]


@pytest.mark.slow
def test_sweep_with_a_model_override(tmp_path, capsys, smoke_dict):
    """--model chain --n-links 2 runs the lumped two-link chain, which is the ziegler
    column: the same labels as the file's own model."""
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(smoke_dict))
    assert main(["sweep", str(path), "--quiet"]) == 0
    ziegler = pd.read_parquet(tmp_path / "tiny.parquet")
    out = tmp_path / "chain.parquet"
    assert main(["sweep", str(path), "--quiet", "--model", "chain", "--n-links", "2", "--out", str(out)]) == 0
    capsys.readouterr()
    from pipeline.study.store import read_results, results_model

    chain, config = read_results(out)
    assert results_model(config).key == "chain2-cubic" and "eta" in chain.columns
    assert list(chain["label"]) == list(ziegler["label"])


@pytest.mark.parametrize(
    "content", [b"", b"PAR1garbage", "plain", "trajectory"], ids=["empty", "corrupt", "plain-parquet", "trajectory"]
)
def test_plot_of_a_file_that_is_not_a_results_table_is_one_line(content, tmp_path, capsys):
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = tmp_path / "x.parquet"
    if content == "plain":
        pd.DataFrame({"a": [1.0]}).to_parquet(path)
    elif content == "trajectory":  # pipeline metadata of another kind (as simulate writes)
        table = pa.table({"t": [0.0]}).replace_schema_metadata({b"pipeline": b'{"summary": {}}'})
        pq.write_table(table, path)
    else:
        path.write_bytes(content)
    assert main(["plot", str(path), "--figures-dir", str(tmp_path / "fig")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pipeline plot: error:") and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "fig").exists()


@pytest.mark.slow
def test_plot_flags_reach_the_charts(tmp_path, smoke_dict):
    """--style, --dpi, --references and --column: the charts the flags ask for."""
    import yaml

    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(smoke_dict))
    assert main(["sweep", str(config), "--quiet"]) == 0
    results = smoke_dict["output"]
    figures = tmp_path / "fig"
    argv = ["plot", results, "--figures-dir", str(figures), "--style", "paper", "--dpi", "150", "--references", "off"]
    assert main(argv) == 0
    assert sorted(p.name for p in figures.iterdir()) == ["tiny-amplitude.png", "tiny-stability.png"]
    assert main(["plot", results, "--figures-dir", str(tmp_path / "g"), "--column", "growth_rate"]) == 0
    assert [p.name for p in (tmp_path / "g").iterdir()] == ["tiny-map-growth_rate.png"]
    assert main(["plot", results, "--dpi", "0"]) == 2


@pytest.mark.parametrize(
    "argv",
    [["hopf", "--c", "0"], ["hopf", "--c", "nan"],
     ["hopf", "--model", "chain", "--n-links", "3", "--tip-inertia", "-0.01"],
     ["boundary", "--limit", "--mu", "0"], ["boundary", "--mu", "1", "2", "--beta", "1", "2", "3"],
     ["boundary", "--eta", "0.1"], ["boundary", "--mu", "-1"], ["boundary", "--model", "chain", "--tip-mass", "nan"],
     ["boundary", "--model", "chain", "--n-links", "99"], ["hopf", "--n-links", "0"],
     ["hopf", "--model", "chain", "--n-links", "41"]],
)  # fmt: skip
def test_hopf_and_boundary_refuse_bad_values_in_one_line(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "allowed:" in err and "Traceback" not in err


@pytest.mark.parametrize(
    ("argv", "allowed"),
    [(["hopf", "--n-links", "0"], "allowed: --n-links 2"),  # ziegler: two bars, fixed
     (["hopf", "--model", "chain", "--n-links", "0"], "allowed: --n-links 1 to 40"),
     (["hopf", "--model", "chain", "--n-links", "41", "--json"], "allowed: --n-links 1 to 40"),
     (["hopf", "--model", "chain", "--n-links", "-3"], "allowed: --n-links 1 to 40")],
)  # fmt: skip
def test_hopf_with_links_outside_the_models_range_says_the_range(argv, allowed, capsys):
    """Links outside the model's n_links_range: one line ending with the range the
    model states (ziegler 2 only, the chain 1 to 40), exit 2, nothing printed."""
    from pipeline.models import REGISTRY

    assert REGISTRY["ziegler"].n_links_range == (2, 2) and REGISTRY["chain"].n_links_range == (1, 40)
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1
    assert captured.err.startswith("pipeline hopf: error: ") and captured.err.rstrip().endswith(allowed)


def test_version_and_a_mistyped_subcommand(capsys):
    from pipeline import __version__

    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0 and capsys.readouterr().out.strip() == f"pipeline {__version__}"
    assert main(["sweeep", "configs/smoke.yaml"]) == 2
    err = capsys.readouterr().err
    assert "did you mean 'sweep'?" in err and err.count("\n") == 1


def test_verify_beck_refuses_a_figure_path_of_the_wrong_kind(tmp_path, capsys):
    assert main(["verify", "beck", "--no-simulation", "--figure", str(tmp_path / "chart.txt")]) == 2
    assert "allowed: a .png, .svg or .pdf file" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv",
    [["verify", "beck", "--no-simulation", "--out", "{file}"], ["verify", "herrmann-jong", "--out", "{file}/r.json"],
     ["simulate", "--out", "{file}"], ["simulate", "--out", "{file}/sub"]],
)  # fmt: skip
def test_output_paths_are_checked_before_any_work(argv, tmp_path, capsys):
    """A file where a folder or a .json report belongs is refused at once, and kept."""
    sentinel = tmp_path / "sentinel.txt"
    sentinel.write_text("keep me")
    assert main([part.replace("{file}", str(sentinel)) for part in argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert sentinel.read_text() == "keep me"


@pytest.mark.parametrize(
    "argv", [["simulate", "--set", "mu="], ["sweep", "configs/smoke.yaml", "--set", "c="],
             ["verify", "beck", "--config", "configs/herrmann_jong.yaml"]],
)  # fmt: skip
def test_options_that_would_be_silently_ignored_are_refused(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "allowed" in err


@pytest.mark.parametrize(
    "argv",
    [["hopf", "--lam", "99"], ["verify", "herrmann-jong", "--figure", "x.png"],
     ["verify", "herrmann-jong", "--no-simulation"], ["cache", "list", "--dry-run"],
     ["cache", "list", "--older-than", "3"], ["cache", "clean", "--older-than", "-1"]],
)  # fmt: skip
def test_options_a_command_does_not_use_are_refused(argv, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_verify_finds_its_config_from_any_directory(tmp_path, monkeypatch):
    from pipeline.study.verify import config_path

    monkeypatch.chdir(tmp_path)
    assert config_path() == ROOT / "configs" / "herrmann_jong.yaml"
    assert config_path("mine.yaml") == Path("mine.yaml")  # a given path stays as given
    monkeypatch.chdir(ROOT)
    assert config_path() == Path("configs") / "herrmann_jong.yaml"


def test_the_first_numba_run_says_it_compiles(tmp_path, capsys, smoke_dict, monkeypatch):
    """Before numba compiles a kernel the sweep says so on stderr, once; a kernel in
    the cache, a numpy sweep or a fully cached rerun say nothing (numba itself is
    replaced: compiling for real takes 10 s)."""
    import pipeline.engines.numba_engine as numba_engine
    import pipeline.engines.numba_flow as numba_flow
    from pipeline.cli import compile_kernels
    from pipeline.study import kernels
    from pipeline.study.config import config_from_dict
    from pipeline.study.kernels import COMPILING, has_pending_chunks

    compiled: list[str] = []
    monkeypatch.setattr(kernels, "_start_children", lambda model, kinds: [])  # children would compile for real
    for module, kind in ((numba_engine, "kernel"), (numba_flow, "flow")):
        monkeypatch.setattr(module, "kernels_cached", lambda models, kind=kind: kind in compiled)
        monkeypatch.setattr(module, "warm_up", lambda models, kind=kind: compiled.append(kind))
    numba_config = config_from_dict({**smoke_dict, "solver": {"t_end": 200, "engine": "numba"}})
    assert numba_config.solver.certify  # so the shooting's flow kernel is needed too
    assert compile_kernels(numba_config) is True
    said = capsys.readouterr().err.splitlines()
    model_key = numba_config.model.resolve().key
    both = "kernels (integrator and shooting flow)"
    assert said[0] == COMPILING.format(kernels=both, model=model_key) and said[1].startswith("compiled in ")
    assert sorted(compiled) == ["flow", "kernel"]  # each once
    assert compile_kernels(numba_config) is False and capsys.readouterr().err == ""  # now cached
    compiled.remove("flow")  # the flow alone missing: only it compiles
    assert compile_kernels(numba_config) is True
    flow_alone = COMPILING.format(kernels="kernel (shooting flow)", model=model_key)
    assert capsys.readouterr().err.splitlines()[0] == flow_alone
    compiled.clear()
    no_cycles = config_from_dict({**smoke_dict, "solver": {"t_end": 200, "engine": "numba", "certify": False}})
    assert compile_kernels(no_cycles) is True and compiled == ["kernel"]  # only what the study runs
    assert "(integrator)" in capsys.readouterr().err
    compiled.clear()
    assert compile_kernels(config_from_dict(smoke_dict)) is False  # the numpy engine
    compiled.clear()  # simulate's point: both kernels even without certify (the flow records), no chunk cache
    with monkeypatch.context() as patch:
        patch.setattr(kernels, "has_pending_chunks", lambda config, force=False: False)
        assert compile_kernels(no_cycles, point=True) is True and sorted(compiled) == ["flow", "kernel"]
    capsys.readouterr()
    smoke_dict = {**smoke_dict, "grid": {"lam": {"values": [1.0]}, "mu": {"values": [0.5]}},
                  "solver": {"t_end": 50, "t_max": 50, "engine": "numpy"}}  # fmt: skip
    numpy_config = config_from_dict(smoke_dict)
    assert has_pending_chunks(numpy_config, force=False)
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(smoke_dict))
    assert main(["sweep", str(path), "--quiet"]) == 0
    assert "compiling" not in capsys.readouterr().err
    # Every chunk cached: nothing would run, so nothing would compile (unless --force).
    assert not has_pending_chunks(numpy_config, force=False) and has_pending_chunks(numpy_config, force=True)


def test_info_describes_a_results_file(tmp_path, capsys):
    from test_export import synthetic  # tests/ is on sys.path (pytest rootdir-relative import)

    from pipeline import __version__
    from pipeline.study.store import write_results

    frame, config = synthetic(tmp_path)
    results = str(write_results(frame, config.output, config.to_dict()))
    assert main(["info", results, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["rows"] == len(frame) == 6 and info["shape"] == [3, 2] and info["model"] == "ziegler-cubic"
    assert info["labels"] == {k: int(v) for k, v in frame["label"].value_counts(sort=False).items()}
    assert info["axes"]["lam"] == {"num": 3, "first": 1.0, "last": 2.0, "scale": "linear"}
    from pipeline.engines.registry import resolve_engine

    assert info["file_bytes"] == Path(results).stat().st_size and info["engine_asked"] == config.solver.engine
    assert info["engine"] == resolve_engine(config.solver.engine) and info["computed_at"].endswith("Z")
    assert info["package_version"] == __version__ and info["fixed"]["kappa"] == 2.0
    assert info["cache"]["exists"] is False and ".cache" in info["cache"]["path"]  # never swept
    assert main(["info", results]) == 0
    text = capsys.readouterr().out
    assert "ziegler-cubic" in text and "6 rows (3 x 2 grid, 3 inferred" in text and "stable 3" in text
    computed = next(line for line in text.splitlines() if line.strip().startswith("computed"))
    assert info["computed_at"] in computed and f"pipeline {__version__}" in computed
    assert f"engine {info['engine']} (solver.engine {config.solver.engine})" in computed
    plain = tmp_path / "plain.parquet"
    pd.DataFrame({"a": [1.0]}).to_parquet(plain)
    for bad in (plain, tmp_path / "missing.parquet"):
        assert main(["info", str(bad)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("pipeline info: error:") and err.count("\n") == 1


def test_hopf_says_why_it_takes_no_load(capsys):
    assert main(["hopf", "--lam", "99"]) == 2
    err = capsys.readouterr().err
    assert "--lam 99" in err and "lam is what hopf solves for" in err and "allowed:" in err


# --- issue 14: the remaining gaps ------------------------------------------------------


def test_one_version_everywhere(capsys):
    """pipeline/_version.py is the one source: the package, --version and pyproject
    (which reads it: no second version written there)."""
    import tomllib

    import pipeline
    from pipeline._version import __version__

    assert pipeline.__version__ == __version__
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "pipeline._version.__version__"}
    assert f"## {__version__.split('.dev')[0]}" in (ROOT / "CHANGELOG.md").read_text()
    with pytest.raises(SystemExit):
        main(["--version"])
    assert capsys.readouterr().out.strip() == f"pipeline {__version__}"


class _ClosedPipe:
    """A stdout whose reader has gone away: every write raises BrokenPipeError."""

    def write(self, text):
        raise BrokenPipeError(32, "Broken pipe")

    def flush(self):
        pass


@pytest.mark.parametrize("argv", [["boundary", "--mu", "0.1"], ["info", "{results}"], ["hopf", "--mu", "0.5"]])
def test_a_reader_that_goes_away_ends_the_command_quietly(argv, tmp_path, monkeypatch, capsys):
    from test_export import synthetic

    from pipeline.cli import EXIT_BROKEN_PIPE
    from pipeline.study.store import write_results

    frame, config = synthetic(tmp_path)
    results = str(write_results(frame, config.output, config.to_dict()))
    monkeypatch.setattr("sys.stdout", _ClosedPipe())
    assert main([part.replace("{results}", results) for part in argv]) == EXIT_BROKEN_PIPE == 141
    assert capsys.readouterr().err == ""


@pytest.mark.slow  # a fresh interpreter imports the package: 2-8 s on the shared machine
def test_a_closed_pipe_gives_no_traceback_in_a_real_process(tmp_path):
    """`pipeline boundary ... | head -1` as a shell runs it: more output than a pipe
    holds, the reader closes after one line."""
    import subprocess
    import sys

    mu = [f"{0.001 * i:.3f}" for i in range(3000)]
    process = subprocess.Popen([sys.executable, "-m", "pipeline", "boundary", "--mu", *mu], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, cwd=tmp_path)  # fmt: skip
    process.stdout.readline()
    process.stdout.close()
    _, err = process.communicate(timeout=60)
    assert process.returncode == 141 and b"Traceback" not in err and err == b""


@pytest.mark.parametrize("command", ["plot", "info", "export"])
def test_a_directory_as_the_results_file_is_one_line_saying_what_is_expected(command, tmp_path, capsys):
    from test_export import synthetic

    from pipeline.study.store import write_results

    frame, config = synthetic(tmp_path)
    write_results(frame, config.output, config.to_dict())
    extra = ["--to", "csv"] if command == "export" else []
    assert main([command, str(tmp_path), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{tmp_path}: is a directory" in err and "a results .parquet file" in err
    assert "synthetic.parquet" in err  # what it holds
    assert main([command, str(tmp_path / "nothing.parquet"), *extra]) == 2
    assert "nothing.parquet: no such file" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["plot", "info"])
def test_plot_and_info_refuse_rows_that_are_not_the_stored_grid(command, tmp_path, capsys):
    import pyarrow.parquet as pq
    from test_export import synthetic

    from pipeline.study.store import write_results

    frame, config = synthetic(tmp_path)
    results = write_results(frame, config.output, config.to_dict())
    table = pq.read_table(results)
    pq.write_table(table.slice(1, 5).replace_schema_metadata(table.schema.metadata), results)
    extra = ["--figures-dir", str(tmp_path / "fig")] if command == "plot" else []
    assert main([command, str(results), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "5 rows, but its stored config's grid" in err and str(results) in err
    assert not (tmp_path / "fig").exists() and capsys.readouterr().out == ""


def test_info_and_plot_of_a_basins_table(tmp_path, capsys):
    from test_export import basins_file

    path = basins_file(tmp_path)
    assert main(["info", str(path)]) == 0
    text = capsys.readouterr().out
    assert "basins table of study 'tinyb'" in text and "3 (3 grid), 4 samples each = 12 runs" in text
    assert "labels       stable 7, limit_cycle 5 (runs)" in text and "box q1_0 [-0.1, 0.1], seed 1" in text
    fixed = next(line for line in text.splitlines() if line.startswith("  fixed"))
    assert "q1_0" not in fixed and "q2_0" in fixed  # the sampled start is not called fixed
    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["kind"] == "basins" and info["labels"]["stable"] == 7 and info["samples"] == 4
    figures = tmp_path / "fig"
    assert main(["plot", str(path), "--figures-dir", str(figures), "--format", "svg"]) == 0
    assert [p.name for p in figures.iterdir()] == ["b-basins.svg"]
    assert main(["plot", str(path), "--column", "growth_rate"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--column: not used for a basins table" in err


@pytest.mark.parametrize("argv", [["sweep", "configs/smoke.yaml", "--set", "solver.dt=null"],
                                  ["sweep", "configs/smoke.yaml", "--set", "mu=~"],
                                  ["simulate", "--set", "q1_0=null"]])  # fmt: skip
def test_set_null_is_refused_not_dropped(argv, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "null is not a value" in err and "allowed:" in err
    assert not (tmp_path / "out").exists()


def _subcommands():
    import argparse

    from pipeline.cli import build_parser

    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return sub.choices


@pytest.mark.parametrize("command", sorted(_subcommands()))
def test_every_option_has_help_with_its_default(command):
    """Every argument of every subcommand says what it is; one that has a default
    (not None/False) names it or says whose it is."""
    import argparse

    for action in _subcommands()[command]._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        assert action.help, (command, action.dest)
        if action.default not in (None, False, []) and action.option_strings:
            assert "default" in action.help, (command, action.option_strings, action.help)


@pytest.mark.parametrize("argv", [["info", "x.parquet", "--jsno"], ["export", "x.parquet", "--to", "xml"],
                                  ["cache", "lst"], ["plot", "x.parquet", "--styel", "paper"],
                                  ["infoo", "x"]])  # fmt: skip
def test_mistyped_options_and_subcommands_are_one_line(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and err.startswith("pipeline")


def test_ctrl_c_in_a_sweep_says_how_many_chunks_are_kept(tmp_path, monkeypatch, capsys):
    """Interrupted after 1 of its 3 chunks (and before any): the count its cache
    holds, not a promise of chunks that never finished; simulate keeps none."""
    from pipeline.study import sweep

    config_file = tmp_path / "tiny.yaml"
    output = tmp_path / "results" / "tiny.parquet"
    raw = {"study": "tiny", "grid": {"lam": {"values": [1.0, 2.0, 3.0]}}, "output": str(output)}
    config_file.write_text(yaml.safe_dump({**raw, "run": {"chunk_size": 1}, "solver": {"engine": "numpy"}}))
    finished = []

    def interrupted(config, **_):
        directory = sweep.cache_directory(config)
        directory.mkdir(parents=True, exist_ok=True)
        for name in finished:
            (directory / f"{name}.chunk").write_bytes(b"")
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep, "run_sweep", interrupted)
    assert main(["sweep", str(config_file), "--quiet"]) == 130
    assert capsys.readouterr().err.strip() == "pipeline: interrupted; kept 0 of 3 chunks; a rerun starts afresh"
    finished.append("chunk-0000000000-0000000001")
    assert main(["sweep", str(config_file), "--quiet"]) == 130
    assert "kept 1 of 3 chunks; a rerun resumes from them" in capsys.readouterr().err

    from pipeline.study import single

    def stopped(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(single, "simulate_point", stopped)
    assert main(["simulate", "--lam", "1", "--engine", "numpy", "--out", str(tmp_path / "sim")]) == 130
    assert capsys.readouterr().err.strip() == "pipeline: interrupted"


def test_sigterm_in_a_sweep_says_what_ctrl_c_says_and_the_handler_is_the_commands(tmp_path, monkeypatch, capsys):
    """SIGTERM during `pipeline sweep` takes Ctrl-C's path: the kept-chunks line, exit
    143 (128 + SIGTERM; Ctrl-C 130). The handler is set while main runs, not before
    nor after (main restores the one it found)."""
    import signal

    from pipeline.cli import EXIT_TERMINATED
    from pipeline.study import sweep

    config_file = tmp_path / "tiny.yaml"
    raw = {"study": "tiny", "grid": {"lam": {"values": [1.0, 2.0, 3.0]}}, "output": str(tmp_path / "r" / "t.parquet")}
    config_file.write_text(yaml.safe_dump({**raw, "run": {"chunk_size": 1}, "solver": {"engine": "numpy"}}))

    def terminated(config, **_):
        directory = sweep.cache_directory(config)
        directory.mkdir(parents=True, exist_ok=True)
        (directory / "chunk-0000000000-0000000001.chunk").write_bytes(b"")
        assert callable(signal.getsignal(signal.SIGTERM))  # main's: the default would end pytest
        signal.raise_signal(signal.SIGTERM)
        raise AssertionError("SIGTERM did not stop the sweep")

    monkeypatch.setattr(sweep, "run_sweep", terminated)
    before = signal.getsignal(signal.SIGTERM)
    assert main(["sweep", str(config_file), "--quiet"]) == EXIT_TERMINATED == 143
    assert capsys.readouterr().err.strip() == "pipeline: interrupted; kept 1 of 3 chunks; a rerun resumes from them"
    assert signal.getsignal(signal.SIGTERM) is before

    def mine(signum, frame):  # a handler of the caller's own: put back too
        raise AssertionError("not called")

    signal.signal(signal.SIGTERM, mine)
    try:
        assert main(["hopf", "--n-links", "0"]) == 2
        assert signal.getsignal(signal.SIGTERM) is mine
        # A caller that ignores SIGTERM (SIG_IGN, as nohup-like wrappers set) keeps ignoring it.
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        seen = []

        def looked(config, **_):
            seen.append(signal.getsignal(signal.SIGTERM))
            raise KeyboardInterrupt

        monkeypatch.setattr(sweep, "run_sweep", looked)
        assert main(["sweep", str(config_file), "--quiet"]) == 130
        assert seen == [signal.SIG_IGN] and signal.getsignal(signal.SIGTERM) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGTERM, before)
    capsys.readouterr()


def test_only_the_command_line_sets_signal_handlers():
    """Library calls (run_sweep, pipeline.sweep, ...) leave the caller's signal
    handlers alone: no module but pipeline/cli.py calls signal.signal."""
    import ast

    import pipeline

    package = Path(pipeline.__file__).parent
    setting = []
    for path in sorted(package.rglob("*.py")):
        text = path.read_text()
        if "signal" not in text:
            continue
        tree = ast.parse(text)
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "signal":
                if isinstance(node.func.value, ast.Name) and node.func.value.id == "signal":
                    setting.append(path.relative_to(package).as_posix())
    assert set(setting) == {"cli.py"}


def test_simulate_takes_a_sweeps_engine_by_default():
    """simulate --engine: the choices of the engine registry, default a sweep's (auto:
    numba where installed), so that one point runs the kernels a sweep of it runs."""
    from pipeline.cli import SIMULATE_ENGINES
    from pipeline.engines.registry import ENGINE_NAMES
    from pipeline.study.config import SOLVER_DEFAULTS

    assert set(SIMULATE_ENGINES) == set(ENGINE_NAMES)
    assert _parse(["simulate"]).engine == SOLVER_DEFAULTS["engine"] == "auto"
    assert _parse(["simulate", "--engine", "numpy"]).engine == "numpy"
    with pytest.raises(UsageError, match="--engine: invalid choice: 'fortran'"):
        _parse(["simulate", "--engine", "fortran"])


def test_simulate_says_it_compiles_before_it_runs(tmp_path, monkeypatch, capsys):
    """A point whose kernels numba's cache lacks: COMPILING on stderr before the run,
    as sweep says it (nothing compiles here: the compile is stubbed)."""
    from pipeline.study import kernels, single

    compiled = []
    monkeypatch.setattr(kernels, "missing_kernels", lambda config: ("kernel", "flow"))
    monkeypatch.setattr(kernels, "needed_kernels", lambda config: ("kernel", "flow"))
    monkeypatch.setattr(kernels, "compile_side_by_side", lambda config, kinds: compiled.append(kinds))

    def stopped(*args, **kwargs):
        assert compiled == [("kernel", "flow")]  # compiled first, then run
        raise KeyboardInterrupt

    monkeypatch.setattr(single, "simulate_point", stopped)
    assert main(["simulate", "--lam", "1", "--out", str(tmp_path)]) == 130
    err = capsys.readouterr().err
    assert "compiling the numba kernels (integrator and shooting flow) of ziegler-cubic" in err
    assert "compiled in" in err


def test_the_sweep_summary_counts_runs_too_costly_to_certify(tmp_path, capsys):
    """The paper cycle (lam 4, mu 2) under solver.max_steps 7,999, one step short of its
    Newton's 16 flows x 500 steps per lane: not shot, limit_cycle uncertified; the
    results say so (cycle_status too_long) and so does the label line."""
    from pipeline.study.store import read_results

    config = tmp_path / "costly.yaml"
    out = tmp_path / "costly.parquet"
    config.write_text(yaml.safe_dump({
        "study": "costly", "grid": {"lam": {"values": [4.0]}, "mu": {"values": [2.0]}},
        "initial": {"q1_0": 0.01, "q2_0": 0.01},
        "solver": {"t_end": 400, "t_max": 1200, "engine": "numpy", "max_steps": 7999},  # 7,640 steps to t_max
        "run": {"backend": "sequential"}, "output": str(out),
    }))  # fmt: skip
    assert main(["sweep", str(config), "--quiet"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1].startswith("labels: limit_cycle 1; 1 not certified, shooting too costly (cycle_status too_long")
    frame, _ = read_results(out)
    assert list(frame["cycle_status"]) == ["too_long"] and not frame["certified"].any()


def test_the_label_line_counts_orbits_left_at_the_coarser_step():
    """too_costly: each costly outcome is counted, in the statuses' own words."""
    from pipeline.cli import too_costly

    assert too_costly({"converged": 3, "not_shot": 2}) == ""
    said = too_costly({"too_long": 2, "converged_coarse": 1})
    assert "; 2 not certified, shooting too costly" in said and "; 1 orbits at the coarser step" in said


@pytest.mark.parametrize("value, number", [("-1e-2", -0.01), ("-2.5E-3", -0.0025), ("-.5", -0.5), ("-3", -3.0)])
def test_a_negative_number_in_scientific_notation_is_a_value_not_an_option(value, number):
    """`boundary --gamma -1e-2` was refused as an unknown option -1e-2 (argparse's own
    rule, before Python 3.13, knew only -3 and -.5); every subcommand's parser takes it."""
    from pipeline.cli import build_parser

    assert build_parser().parse_args(["boundary", "--gamma", value]).param_gamma == [number]
    assert build_parser().parse_args(["simulate", "--lam", value]).lam == number
    assert build_parser().parse_args(["hopf", "--gamma", value]).param_gamma == number


def test_an_unknown_option_is_still_one():
    from pipeline.cli import UsageError, build_parser

    with pytest.raises(UsageError, match="unrecognized arguments: -e5"):
        build_parser().parse_args(["boundary", "--gamma", "1", "-e5"])
