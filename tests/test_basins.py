"""Basin-stability fractions (pipeline.study.basins): config validation, seeded
sampling, the binomial standard error, reproducibility whatever the chunking, the
table on disk, the chart, and the fractions against an independent Monte Carlo with
scipy's DOP853 on model.derivative and a classification written here."""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pipeline.classification.classify import LABELS
from pipeline.models import get_model
from pipeline.study.basins import (
    BasinsConfig,
    basin_inputs,
    fraction_columns,
    load_basins,
    read_basins,
    run_basins,
    sample_initial,
    standard_error,
    write_basins,
)
from pipeline.study.config import ConfigError, config_from_dict

MU = 0.5


def lam_cr(mu: float, c: float = 1.0) -> float:
    """The two-bar column's linear flutter load at kappa = beta = 1 (docs/model.md)."""
    return 41 / 28 + mu**2 / (2 * c)


def sweep(grid: dict, **parameters) -> object:
    return config_from_dict(
        {"grid": grid, "parameters": {"mu": MU, **parameters}, "solver": {"engine": "auto", "t_end": 400}},
        "test.yaml",
    )


def box(samples: int = 16, seed: int = 1, half: float = 1.0, **extra) -> BasinsConfig:
    mapping = {"samples": samples, "seed": seed, "box": {"q1_0": [-half, half], "q2_0": [-half, half]}, **extra}
    return BasinsConfig.from_mapping(mapping, "test.yaml", get_model("ziegler"))


# --------------------------------------------------------------------------- statistics


def test_standard_error_is_the_binomial_formula():
    assert standard_error(np.array([0.25]), 16)[0] == pytest.approx(math.sqrt(0.25 * 0.75 / 16))
    assert standard_error(np.array([0.0, 1.0]), 64).tolist() == [0.0, 0.0]
    assert standard_error(np.array([0.5]), 64)[0] == pytest.approx(0.0625)


def test_fraction_columns_count_each_cell_and_sum_to_one():
    labels = np.array(["stable"] * 3 + ["flutter"] + ["limit_cycle"] * 2 + ["stable"] * 2, dtype=object)
    columns = fraction_columns(labels, n_points=2, samples=4)
    assert columns["fraction_stable"].tolist() == [0.75, 0.5]
    assert columns["fraction_flutter"].tolist() == [0.25, 0.0]
    assert columns["fraction_limit_cycle"].tolist() == [0.0, 0.5]
    assert columns["stderr_stable"][0] == pytest.approx(math.sqrt(0.75 * 0.25 / 4))
    total = sum(columns[f"fraction_{label}"] for label in LABELS)
    np.testing.assert_allclose(total, 1.0)


# --------------------------------------------------------------------------- config


@pytest.mark.parametrize(
    ("mapping", "key"),
    [
        ({"samples": 0, "box": {"q1_0": [0, 1]}}, "basins.samples"),
        ({"samples": True, "box": {"q1_0": [0, 1]}}, "basins.samples"),
        ({"samples": 4.0, "box": {"q1_0": [0, 1]}}, "basins.samples"),
        ({"seed": -1, "box": {"q1_0": [0, 1]}}, "basins.seed"),
        ({"sample": 4, "box": {"q1_0": [0, 1]}}, "basins.sample"),
        ({"samples": 4}, "basins"),
        ({"box": {"q1_0": [0, 1]}, "normal": {"q1_0": [0, 1]}}, "basins"),
        ({"box": {"q1_0": [1, 0]}}, "basins.box.q1_0"),
        ({"box": {"q1_0": [0, 4]}}, "basins.box.q1_0"),
        ({"box": {"q1_0": [0, "x"]}}, "basins.box.q1_0[1]"),
        ({"box": {"q1_0": [0, "0.5"]}}, "basins.box.q1_0[1]"),  # a quoted number, as in sweep files
        ({"box": {"q1_0": [0, 1, 2]}}, "basins.box.q1_0"),
        ({"box": {"q3_0": [0, 1]}}, "basins.box.q3_0"),
        ({"box": {"lam": [0, 1]}}, "basins.box.lam"),
        ({"normal": {"q1_0": [0, -1]}}, "basins.normal.q1_0"),
        ({"box": {}}, "basins.box"),
        ([1, 2], "basins"),
    ],
)
def test_bad_sections_are_one_line_errors_naming_file_key_and_allowed(mapping, key):
    with pytest.raises(ConfigError) as err:
        BasinsConfig.from_mapping(mapping, "f.yaml", get_model("ziegler"))
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(f"f.yaml: {key}: ")
    assert "; allowed: " in message


def test_section_round_trips_and_orders_names_as_the_model():
    basins = BasinsConfig.from_mapping({"samples": 8, "seed": 3, "box": {"v1_0": [0, 1], "q2_0": [-1, 1]}}, "f")
    model_ordered = BasinsConfig.from_mapping(basins.to_dict(), "f", get_model("ziegler"))
    assert model_ordered.names == ("q2_0", "v1_0")
    assert BasinsConfig.from_mapping(model_ordered.to_dict(), "f", get_model("ziegler")) == model_ordered


def test_sampled_name_that_is_also_a_grid_axis_or_outside_the_escape_radius_is_refused():
    config = sweep({"q1_0": {"values": [0.1, 0.2]}})
    with pytest.raises(ConfigError, match=r"basins.box.q1_0: q1_0 is also a grid axis"):
        box().check(config)
    wide = config_from_dict({"grid": {"lam": {"values": [1.0]}}, "solver": {"escape_radius": 0.5}}, "t.yaml")
    with pytest.raises(ConfigError, match=r"outside solver.escape_radius"):
        box(half=1.0).check(wide)


def test_command_line_values_are_validated_and_keep_the_distribution():
    basins = box(samples=16, seed=1)
    changed = basins.with_values(samples=32, seed=None)
    assert (changed.samples, changed.seed, changed.ranges) == (32, 1, basins.ranges)
    with pytest.raises(ConfigError, match=r"^command line: basins.samples: .*; allowed: "):
        basins.with_values(samples=0)


def test_load_basins_reads_the_section_beside_the_sweep(tmp_path):
    path = tmp_path / "b.yaml"
    path.write_text(
        "grid: {lam: {values: [1.0, 2.0]}}\nparameters: {mu: 0.5}\n"
        "basins: {samples: 5, seed: 2, normal: {q1_0: [0.1, 0.05]}}\n"
    )
    config, basins = load_basins(path)
    assert config.shape == (2,) and config.fixed["mu"] == 0.5
    assert (basins.samples, basins.seed, basins.distribution, basins.ranges) == (5, 2, "normal", (("q1_0", 0.1, 0.05),))
    path.write_text("grid: {lam: {values: [1.0]}}\nbasins: {samples: 5, box: {q1_0: [-4, 4]}}\n")
    with pytest.raises(ConfigError, match=r"b.yaml: basins.box.q1_0: beyond"):
        load_basins(path)


def test_the_shipped_config_loads():
    from pathlib import Path

    shipped = Path(__file__).resolve().parent.parent / "configs" / "basins_lambda.yaml"
    config, basins = load_basins(shipped)
    assert config.fixed["mu"] == 0.5 and basins.names == ("q1_0", "q2_0")
    lam = config.axes[0].values
    assert min(lam) < lam_cr(0.5) < max(lam)  # across the flutter boundary


# --------------------------------------------------------------------------- sampling


def test_samples_are_seeded_per_point_inside_the_box_and_prefix_stable():
    basins = box(samples=200, seed=7, half=0.3)
    first = sample_initial(basins, 3)
    assert np.array_equal(first["q1_0"], sample_initial(basins, 3)["q1_0"])
    assert np.all(np.abs(first["q1_0"]) <= 0.3) and np.all(np.abs(first["q2_0"]) <= 0.3)
    assert not np.array_equal(first["q1_0"], sample_initial(basins, 4)["q1_0"])  # another cell
    assert not np.array_equal(first["q1_0"], sample_initial(box(200, seed=8, half=0.3), 3)["q1_0"])
    fewer = sample_initial(box(samples=50, seed=7, half=0.3), 3)
    assert np.array_equal(fewer["q1_0"], first["q1_0"][:50])
    # uniform on [-0.3, 0.3]: mean 0 and sd 0.3 / sqrt(3), within 4 standard errors
    assert abs(first["q1_0"].mean()) < 4 * 0.3 / math.sqrt(3) / math.sqrt(200)


def test_normal_samples_have_the_stated_mean_and_spread():
    basins = BasinsConfig.from_mapping({"samples": 4000, "seed": 1, "normal": {"q1_0": [0.2, 0.05]}}, "f")
    draws = sample_initial(basins, 0)["q1_0"]
    assert abs(draws.mean() - 0.2) < 4 * 0.05 / math.sqrt(4000)
    assert draws.std() == pytest.approx(0.05, rel=0.05)


def test_unsampled_initial_values_keep_their_grid_and_fixed_values():
    config = config_from_dict({"grid": {"lam": {"values": [1.0, 2.0]}, "v1_0": {"values": [0.0, 0.1]}},
                               "initial": {"v2_0": 0.02}}, "t.yaml")  # fmt: skip
    basins = box(samples=3, half=0.2)
    runs = basin_inputs(config, basins, np.arange(4))
    assert runs["lam"].tolist() == [1.0] * 6 + [2.0] * 6
    assert runs["v1_0"].tolist() == ([0.0] * 3 + [0.1] * 3) * 2
    assert np.all(runs["v2_0"] == 0.02)
    np.testing.assert_array_equal(runs["q1_0"][3:6], sample_initial(basins, 1)["q1_0"])


def test_batches_that_split_cells_give_the_same_runs_as_whole_cells():
    from pipeline.study.basins import run_batches, run_inputs

    config = sweep({"lam": {"values": [1.0, 2.0, 3.0]}})
    basins = box(samples=4, seed=2, chunk_size=5)
    assert run_batches(3, basins) == [(0, 5), (5, 10), (10, 12)]
    whole = basin_inputs(config, basins, np.arange(3))
    parts = [run_inputs(config, basins, a, b) for a, b in run_batches(3, basins)]
    assert np.concatenate([point for point, _ in parts]).tolist() == [0] * 4 + [1] * 4 + [2] * 4
    for name in ("lam", "q1_0", "q2_0", "v1_0"):
        np.testing.assert_array_equal(np.concatenate([runs[name] for _, runs in parts]), whole[name])


# --------------------------------------------------------------------------- running


@pytest.fixture(scope="module")
def extremes():
    """Two cells: lam 1 (mu 0.5, below lam_cr) and lam 15 (mu 0.1, far above), tiny box."""
    config = config_from_dict(
        {"grid": {"lam": {"values": [1.0, 15.0]}, "mu": {"values": [0.5, 0.1]}},
         "solver": {"engine": "auto", "t_end": 400}}, "t.yaml",
    )  # fmt: skip
    return config, box(samples=12, seed=5, half=0.05)


@pytest.mark.slow  # 9 s in a cold CI run
def test_below_the_boundary_every_sample_is_stable_and_far_above_every_one_flutters(extremes):
    config, basins = extremes
    assert 1.0 < lam_cr(0.5) and 15.0 > 10 * lam_cr(0.1)
    frame = run_basins(config, basins).set_index(["lam", "mu"])
    assert frame.loc[(1.0, 0.5), "fraction_stable"] == 1.0 and frame.loc[(1.0, 0.5), "stderr_stable"] == 0.0
    assert frame.loc[(15.0, 0.1), "fraction_flutter"] == 1.0 and frame.loc[(15.0, 0.1), "stderr_flutter"] == 0.0
    total = sum(frame[f"fraction_{label}"] for label in LABELS)
    np.testing.assert_allclose(total.to_numpy(), 1.0)
    assert (frame["samples"] == 12).all()
    assert list(frame.reset_index().columns[:4]) == ["lam", "mu", "point", "samples"]


@pytest.mark.slow
def test_same_seed_same_table_whatever_the_chunking_and_other_seeds_differ(extremes):
    config, basins = extremes
    whole = run_basins(config, basins)
    split = run_basins(config, BasinsConfig.from_mapping({**basins.to_dict(), "chunk_size": 5}, "t"))
    assert whole.equals(split)  # batches of 5 runs split the cells of 12 samples
    threaded = replace(config, run=replace(config.run, n_jobs=2))
    assert run_basins(threaded, BasinsConfig.from_mapping({**basins.to_dict(), "chunk_size": 7}, "t")).equals(whole)
    other = box(samples=12, seed=6, half=0.05)
    assert not np.array_equal(sample_initial(basins, 0)["q1_0"], sample_initial(other, 0)["q1_0"])


def test_the_table_is_written_atomically_with_its_config(tmp_path, extremes):
    config, basins = extremes
    frame = run_basins(config, basins)
    path = write_basins(frame, tmp_path / "out" / "b.parquet", config, basins)
    back, meta = read_basins(path)
    assert back.equals(frame)
    assert meta["basins"] == basins.to_dict() and meta["parameters"]["c"] == 1.0
    assert [p.name for p in path.parent.iterdir()] == ["b.parquet"]  # no temporary left


def _rewritten(path, frame, meta_edit=None, drop_digest=False):
    """Write ``frame`` over ``path`` under the file's own footer metadata (its
    checksum record kept unless ``drop_digest``; ``meta_edit`` changes the pipeline
    metadata dict), as an edit or a damage that leaves the metadata alone would."""
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    from pipeline.study.integrity import DIGEST_KEY
    from pipeline.study.store import METADATA_KEY

    footer = dict(pq.read_metadata(path).metadata)
    footer.pop(b"ARROW:schema", None)
    if drop_digest:
        footer.pop(DIGEST_KEY)
    if meta_edit is not None:
        footer[METADATA_KEY] = json.dumps(meta_edit(json.loads(footer[METADATA_KEY]))).encode()
    pq.write_table(pa.Table.from_pandas(frame, preserve_index=False).replace_schema_metadata(footer), path)


def test_a_basins_file_whose_values_changed_is_refused_by_its_checksum(tmp_path, extremes):
    """One sample of a cell moved to another label (stderrs recomputed: a valid table,
    as written fresh it reads) under the file's old metadata: refused in one line."""
    from pipeline.study.basins_file import read_basins_table
    from pipeline.study.store import ResultsError

    config, basins = extremes
    frame = run_basins(config, basins)
    path = write_basins(frame, tmp_path / "b.parquet", config, basins)
    k = basins.samples
    names = [column[len("fraction_") :] for column in frame if column.startswith("fraction_")]
    top = max(names, key=lambda name: frame.at[0, f"fraction_{name}"])
    other = next(name for name in names if name != top)
    edited = frame.copy()
    edited.at[0, f"fraction_{top}"] = (round(frame.at[0, f"fraction_{top}"] * k) - 1) / k
    edited.at[0, f"fraction_{other}"] = (round(frame.at[0, f"fraction_{other}"] * k) + 1) / k
    for name in (top, other):
        f = edited.at[0, f"fraction_{name}"]
        edited.at[0, f"stderr_{name}"] = math.sqrt(f * (1.0 - f) / k)
    fresh = write_basins(edited, tmp_path / "fresh.parquet", config, basins)
    assert read_basins_table(fresh).frame.equals(edited)  # the edit is a valid table
    _rewritten(path, edited)
    with pytest.raises(ResultsError, match="do not match their checksum") as caught:
        read_basins_table(path)
    assert "\n" not in str(caught.value) and str(path) in str(caught.value)
    # A file of version 1 predates the checksum: refused ("re-run"); a version 2 file must carry one.
    _rewritten(fresh, edited, meta_edit=lambda meta: {**meta, "schema_version": 1}, drop_digest=True)
    with pytest.raises(ResultsError, match="basins schema version 1, this pipeline reads 2 .* re-run"):
        read_basins_table(fresh)
    _rewritten(path, edited, drop_digest=True)
    with pytest.raises(ResultsError, match="no checksum"):
        read_basins_table(path)


def _reference_fractions(model, lam: float, mu: float, q0: np.ndarray, t_end: float = 400.0) -> dict[str, float]:
    """Independent Monte Carlo: every sample integrated by scipy's DOP853 on
    model.derivative (all in one system), classified here: escaped beyond 2 pi ->
    flutter; last-fifth amplitude below 1 % of its start and still falling (below half
    the fifth before) -> stable; bounded and not
    decaying over the last two fifths (ratio of maxima 0.9..1.1) -> limit_cycle."""
    n = q0.shape[1]
    params = model.batch(n, lam=np.full(n, lam), mu=np.full(n, mu))
    y0 = np.vstack([q0, np.zeros_like(q0)])
    rhs = lambda _t, y: model.derivative(params, y.reshape(4, n)).ravel()  # noqa: E731
    t = np.linspace(0.0, t_end, 4001)
    solution = solve_ivp(rhs, (0.0, t_end), y0.ravel(), method="DOP853", t_eval=t, rtol=1e-8, atol=1e-10)
    q = np.abs(solution.y.reshape(4, n, -1)[:2]).max(axis=0)  # (n, times)
    counts = dict.fromkeys(LABELS, 0)
    fifth = t.size // 5
    for run in range(n):
        late, before = q[run, -fifth:].max(), q[run, -2 * fifth : -fifth].max()
        if not np.isfinite(q[run]).all() or q[run].max() > 2 * np.pi:
            counts["flutter"] += 1
        elif late < 1e-2 * q[run, 0] and late < 0.5 * before:
            counts["stable"] += 1
        elif late > 1e-2 and 0.9 < late / before < 1.1:
            counts["limit_cycle"] += 1
        else:
            counts["undetermined"] += 1
    return {label: count / n for label, count in counts.items()}


@pytest.mark.parametrize(
    ("lam", "expected"),
    [pytest.param(1.3, "stable", marks=pytest.mark.slow), (2.0, "limit_cycle")],  # 1.3: ~5 s (shooting)
)
def test_fractions_agree_with_an_independent_monte_carlo(lam, expected):
    """16 samples from [-1, 1]^2 rad per side, drawn independently: the fractions of
    both agree within 3 standard errors of their difference (exactly, when both
    are 0 or 1)."""
    config = sweep({"lam": {"values": [lam]}})
    basins = box(samples=16, seed=11, half=1.0)
    frame = run_basins(config, basins)
    model = config.model.resolve()
    q0 = np.random.default_rng(99).uniform(-1.0, 1.0, size=(2, 16))
    reference = _reference_fractions(model, lam, MU, q0)
    assert reference[expected] == 1.0  # the cell is clearly single-outcome
    for label in LABELS:
        ours, theirs = frame[f"fraction_{label}"].iloc[0], reference[label]
        error = math.hypot(standard_error(np.array(ours), 16), standard_error(np.array(theirs), 16))
        assert abs(ours - theirs) <= 3 * error + 1e-12, label


# --------------------------------------------------------------------------- CLI, chart


def _parser():
    from pipeline import cli_basins

    parser = argparse.ArgumentParser()
    cli_basins.add_parser(parser.add_subparsers(dest="command"))
    return parser


def test_cli_runs_a_basins_file_and_draws_its_chart(tmp_path, capsys):
    path = tmp_path / "b.yaml"
    path.write_text(
        "grid: {lam: {values: [1.0, 15.0]}}\nparameters: {mu: 0.1}\n"
        "basins: {samples: 4, seed: 1, box: {q1_0: [-0.05, 0.05]}}\n"
    )
    out, figure = tmp_path / "b.parquet", tmp_path / "b.png"
    args = _parser().parse_args(["basins", str(path), "--samples", "3", "--out", str(out), "--figure", str(figure)])
    assert args.handler(args) == 0
    frame, meta = read_basins(out)
    assert meta["basins"]["samples"] == 3 and frame["fraction_stable"].tolist() == [1.0, 0.0]
    assert figure.stat().st_size > 0
    assert "lam 15: flutter 1.000 +- 0.000" in capsys.readouterr().out
    bad = _parser().parse_args(["basins", str(path), "--seed", "-2", "--out", str(out)])
    with pytest.raises(ConfigError, match=r"^command line: basins.seed: "):
        bad.handler(bad)


def test_chart_stacks_fractions_in_1d_and_maps_one_outcome_in_2d():
    import pandas as pd

    from pipeline.report.basins_chart import basins_chart

    one = pd.DataFrame({"lam": [1.0, 2.0], "point": [0, 1], "samples": 4,
                        "fraction_stable": [1.0, 0.25], "stderr_stable": [0.0, 0.2165],
                        "fraction_flutter": [0.0, 0.75], "stderr_flutter": [0.0, 0.2165]})  # fmt: skip
    fig = basins_chart(one)
    ax = fig.axes[0]
    heights = {p.get_gid(): [] for p in ax.patches}
    for patch in ax.patches:
        heights[patch.get_gid()].append(patch.get_height())
    assert heights == {"fraction-stable": [1.0, 0.25], "fraction-flutter": [0.0, 0.75]}
    assert any(c.get_gid() == "stderr-stable" for c in ax.collections)
    two = pd.DataFrame({"lam": [1.0, 1.0, 2.0, 2.0], "q1_0": [0.1, 0.2, 0.1, 0.2], "samples": 4,
                        "fraction_stable": [1.0, 0.5, 0.25, 0.0], "stderr_stable": 0.0})  # fmt: skip
    mesh = next(c for c in basins_chart(two, outcome="stable").axes[0].collections if c.get_gid() == "fraction-map")
    assert sorted(np.asarray(mesh.get_array()).ravel().tolist()) == [0.0, 0.25, 0.5, 1.0]
    with pytest.raises(ValueError, match="unknown outcome"):
        basins_chart(two, outcome="chaos")


@pytest.mark.slow
def test_just_above_the_boundary_every_sample_reaches_the_one_small_cycle():
    """lam 1.60 > lam_cr 1.589 at mu 0.5: a supercritical Hopf point (one small cycle,
    about 0.25 rad), so every start in [-1, 1]^2 ends on it; the reference integrates
    long enough (2000 s) for the slow approach from large starts to settle."""
    lam = 1.6
    assert lam > lam_cr(MU)
    config = sweep({"lam": {"values": [lam]}})
    frame = run_basins(config, box(samples=16, seed=11, half=1.0))
    q0 = np.random.default_rng(99).uniform(-1.0, 1.0, size=(2, 16))
    reference = _reference_fractions(config.model.resolve(), lam, MU, q0, t_end=2000.0)
    assert reference["limit_cycle"] == 1.0
    assert frame["fraction_limit_cycle"].iloc[0] == 1.0


# --------------------------------------------------------------------------- normal: reach


@pytest.mark.parametrize(
    ("pair", "why"),
    [([3.0, 0.1], "reaches 3.6 rad, beyond"), ([0.0, 0.6], "reaches 3.6 rad, beyond"), ([0.0, -0.1], "< 0")],
)
def test_a_normal_that_reaches_beyond_pi_is_refused_at_load_in_one_line(tmp_path, pair, why):
    path = tmp_path / "n.yaml"
    path.write_text(f"grid: {{lam: {{values: [1.0]}}}}\nbasins: {{samples: 4, normal: {{q1_0: {pair}}}}}\n")
    with pytest.raises(ConfigError) as err:
        load_basins(path)
    message = str(err.value)
    assert message.startswith(f"{path}: basins.normal.q1_0: ") and why in message
    assert "\n" not in message and "; allowed: " in message and "6 sd" in message


def test_a_normal_that_reaches_the_escape_radius_is_refused_and_the_command_says_so(tmp_path, capsys):
    from pipeline.cli import main

    path = tmp_path / "n.yaml"
    path.write_text("grid: {lam: {values: [1.0]}}\nsolver: {escape_radius: 1.0}\n"
                    "basins: {samples: 4, normal: {q1_0: [0.0, 0.2]}}\n")  # fmt: skip
    with pytest.raises(ConfigError, match=r"basins.normal.q1_0: mean 0 \+- 6 sd 0.2 reaches 1.2 rad, it is outside"):
        load_basins(path)
    assert main(["basins", str(path), "--out", str(tmp_path / "n.parquet")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "basins.normal.q1_0" in err and "Traceback" not in err
    assert not (tmp_path / "n.parquet").exists()


def test_normal_draws_stay_within_six_standard_deviations():
    basins = BasinsConfig.from_mapping({"samples": 20000, "normal": {"q1_0": [0.5, 0.4]}}, "f", get_model("ziegler"))
    draws = sample_initial(basins, 0)["q1_0"]
    assert np.all(np.abs(draws - 0.5) <= 6 * 0.4) and np.all(np.abs(draws) <= math.pi)


# --------------------------------------------------------------------------- chunk cache: resume


class Interrupt(Exception):
    """Stands for Ctrl-C after the first stored chunk."""


def small_study(tmp_path):
    """Two cells (lam 1 below lam_cr(0.1) = 1.469, lam 15 far above), 4 samples each,
    batches of 2 runs: 4 chunks (no shooting for orbits: these runs need none, and it
    costs seconds)."""
    config = config_from_dict(
        {"grid": {"lam": {"values": [1.0, 15.0]}}, "parameters": {"mu": 0.1}, "run": {"n_jobs": 1},
         "solver": {"engine": "auto", "t_end": 400, "certify": False}, "output": str(tmp_path / "b.parquet")},
        "t.yaml",
    )  # fmt: skip
    return config, box(samples=4, seed=3, half=0.05, chunk_size=2)


def test_an_interrupted_study_resumes_without_recomputing_finished_chunks(tmp_path):
    from pipeline.study.basins import basins_cache_directory, basins_study

    config, basins = small_study(tmp_path)

    def stop(start, stop):
        raise Interrupt

    with pytest.raises(Interrupt):
        basins_study(config, basins, on_chunk=stop)
    directory = basins_cache_directory(config, basins)
    assert len(list(directory.glob("*.chunk"))) == 1 and not config.output.exists()
    computed = []
    again = basins_study(config, basins, on_chunk=lambda a, b: computed.append((a, b)))
    assert (again.computed_chunks, again.cached_chunks) == (3, 1) and len(computed) == 3
    assert (0, 2) not in computed  # the chunk finished before the interruption
    assert again.frame["fraction_stable"].tolist() == [1.0, 0.0]  # lam 1 < 41/28 + 0.1^2/2 < 15
    assert again.frame["fraction_flutter"].tolist() == [0.0, 1.0]
    assert again.frame.equals(run_basins(config, basins))  # the same as a study without cache
    third = basins_study(config, basins)
    assert (third.computed_chunks, third.cached_chunks) == (0, 4) and third.frame.equals(again.frame)
    fresh = basins_study(config, basins, fresh=True)
    assert (fresh.computed_chunks, fresh.cached_chunks) == (4, 0)


def test_a_damaged_or_foreign_chunk_is_said_removed_and_recomputed(tmp_path, capsys):
    from pipeline.study.basins import basins_cache_directory, basins_study

    config, basins = small_study(tmp_path)
    first = basins_study(config, basins)
    files = sorted(basins_cache_directory(config, basins).glob("*.chunk"))
    data = bytearray(files[1].read_bytes())
    data[-5] ^= 0xFF
    files[1].write_bytes(bytes(data))
    files[2].write_bytes(files[3].read_bytes())  # another chunk's file under this name
    again = basins_study(config, basins)
    assert (again.computed_chunks, again.cached_chunks) == (2, 2) and again.frame.equals(first.frame)
    err = capsys.readouterr().err
    assert err.count("is damaged") == 2 and err.count("\n") == 2


def test_a_chunk_whose_draws_differ_from_the_study_fails_its_check(tmp_path):
    import pyarrow as pa

    from pipeline.study.basins import check_chunk
    from pipeline.study.chunks import ChunkError

    config, basins = small_study(tmp_path)
    good = pa.table({"run": np.arange(0, 2), "point": np.zeros(2, dtype=np.int64),
                     "q1_0": sample_initial(basins, 0)["q1_0"][:2], "q2_0": sample_initial(basins, 0)["q2_0"][:2],
                     "label": ["stable", "stable"]})  # fmt: skip
    assert check_chunk(good, config, basins, 0, 2).tolist() == ["stable", "stable"]
    moved = good.set_column(2, "q1_0", pa.array(good.column("q1_0").to_numpy() + 1e-15))
    with pytest.raises(ChunkError, match="q1_0 differs"):
        check_chunk(moved, config, basins, 0, 2)
    with pytest.raises(ChunkError, match="unknown label"):
        check_chunk(good.set_column(4, "label", pa.array(["stable", "wobbly"])), config, basins, 0, 2)
    with pytest.raises(ChunkError, match="run indices"):
        check_chunk(good, config, basins, 2, 4)


def test_an_interrupted_threaded_study_keeps_what_finished_and_resumes(tmp_path):
    from pipeline.study.basins import basins_study

    config, basins = small_study(tmp_path)
    config = replace(config, run=replace(config.run, n_jobs=2))

    def stop(start, stop):
        raise Interrupt

    with pytest.raises(Interrupt):
        basins_study(config, basins, on_chunk=stop)
    again = basins_study(config, basins)
    assert again.cached_chunks >= 1 and again.computed_chunks + again.cached_chunks == 4
    assert again.frame["fraction_stable"].tolist() == [1.0, 0.0]


def test_a_copied_basins_file_does_not_replace_the_originals_table(tmp_path, capsys):
    """A basins table records its sweep file (store.SOURCE_KEY) like a results file:
    a copy of the config that keeps its study and output is refused without --force
    (hostile 53: replaced silently), the original's rerun replaces it."""
    from pipeline.study.store import SOURCE_KEY, read_metadata

    text = (
        "study: b\ngrid: {lam: {values: [1.0]}}\nparameters: {mu: 0.1}\n"
        f"output: {tmp_path / 'b.parquet'}\nbasins: {{samples: 2, seed: 1, box: {{q1_0: [-0.05, 0.05]}}}}\n"
    )
    original, copy = tmp_path / "b.yaml", tmp_path / "copy.yaml"
    original.write_text(text)
    copy.write_text(text)
    run = _parser().parse_args(["basins", str(original)])
    assert run.handler(run) == 0
    assert read_metadata(tmp_path / "b.parquet")[SOURCE_KEY] == "b.yaml"
    again = _parser().parse_args(["basins", str(copy)])
    from pipeline.cli import UsageError

    with pytest.raises(UsageError, match="not of this sweep file .*copy.yaml; not replaced"):
        again.handler(again)
    rerun = _parser().parse_args(["basins", str(original)])
    assert rerun.handler(rerun) == 0
