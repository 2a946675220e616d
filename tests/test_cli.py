"""The command line: thin subcommands, one-line errors with exit status 2."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.cli import main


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


def test_sweep_runs_a_config_and_reports(tmp_path, capsys, smoke_dict):
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(smoke_dict))
    assert main(["sweep", str(path), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "runs/s" in out and "labels:" in out and "limit_cycle 1" in out
    assert (tmp_path / "tiny.parquet").exists()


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
    assert "parameters.mu" in err and ">= 0" in err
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
