"""The Python front door (pipeline.api, re-exported by pipeline): sweep, read,
simulate, boundary and the Study object."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import pipeline
from pipeline.api import Simulation, Study, sweep_overrides
from pipeline.study.config import ConfigError
from pipeline.study.store import columns_for

#: 41/28 + mu^2 / (2 c): the damped flutter load of the paper's column (docs/model.md).
VANISHING = 41.0 / 28.0
UNDAMPED = 3.5 - math.sqrt(2.0)


def quick_dict(folder: Path) -> dict:
    """A 2 x 3 sweep of runs that decide fast with the numpy engine: lam 1 below
    lam_cr(mu) = 41/28 + mu^2/2 (decays), lam 15 far above it (escapes)."""
    return {
        "study": "quick",
        "grid": {"lam": {"values": [1.0, 15.0]}, "mu": {"start": 0.5, "stop": 1.1, "num": 3}},
        "solver": {"t_end": 200, "t_max": 400, "engine": "numpy"},
        "run": {"chunk_size": 4, "n_jobs": 1, "backend": "sequential"},
        "output": str(folder / "out" / "quick.parquet"),
    }


@pytest.fixture
def quick(tmp_path) -> dict:
    return quick_dict(tmp_path)


@pytest.fixture(scope="module")
def memory(tmp_path_factory) -> tuple[Study, Path]:
    """The quick sweep run in memory, from an empty working directory (returned)."""
    folder = tmp_path_factory.mktemp("memory")
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(folder)
        return pipeline.sweep(quick_dict(folder), in_memory=True), folder


def test_the_package_exports_its_api_explicitly():
    for name in pipeline.__all__:
        assert hasattr(pipeline, name), name
    assert {"sweep", "simulate", "boundary", "read", "Study", "Simulation"} <= set(pipeline.__all__)
    assert (Path(pipeline.__file__).parent / "py.typed").is_file()


@pytest.mark.slow
def test_an_in_memory_sweep_writes_nothing(memory):
    study, folder = memory
    assert isinstance(study, Study) and study.path is None
    assert list(folder.iterdir()) == []  # no results file, no chunk cache, nothing
    assert list(study.frame.columns) == list(columns_for(study.model))
    assert study.model.key == "ziegler-cubic" and study.config.shape == (2, 3)
    counts = study.label_counts()
    assert sum(counts.values()) == 6 and set(counts) == set(study.frame["label"].cat.categories)
    # Exact grid values: the obvious selection finds its rows (linspace gives 0.8000000000000000444).
    assert len(study.frame[study.frame.mu == 0.8]) == 2
    # lam 1 is below lam_cr(mu) = 41/28 + mu^2/2: the damped runs decay.
    assert set(study.frame[study.frame.lam == 1.0]["label"]) == {"stable"}
    assert "stable" not in set(study.frame[study.frame.lam == 15.0]["label"])  # linearly unstable


@pytest.mark.slow
def test_on_disk_equals_in_memory_and_reads_back(quick, memory):
    disk = pipeline.sweep(quick)
    assert disk.path == Path(quick["output"]) and disk.path.is_file()
    pd.testing.assert_frame_equal(memory[0].frame, disk.frame)
    again = pipeline.read(disk.path)
    pd.testing.assert_frame_equal(again.frame, disk.frame)
    assert again.config.fingerprint() == disk.config.fingerprint() and again.path == disk.path


def test_keyword_overrides_reach_the_config(quick):
    study = pipeline.sweep(quick, in_memory=True, t_end=50, t_max=50, kappa=2.0, grid={"lam": {"values": [15.0]}})
    assert study.config.solver.t_end == 50 and study.config.fixed["kappa"] == 2.0
    assert study.config.shape == (1,) and set(study.frame["kappa"]) == {2.0}


def test_override_keywords_map_to_dotted_keys():
    dotted = sweep_overrides(
        {"t_end": 1, "n_jobs": 2, "mu": 0.3, "q1_0": 0.02, "model": "chain", "n_links": 3, "levels": 1,
         "solver__dt": 0.1, "output": Path("x.parquet"), "growth_tol": 1e-3}
    )  # fmt: skip
    assert dotted == {
        "solver.t_end": 1, "run.n_jobs": 2, "parameters.mu": 0.3, "initial.q1_0": 0.02, "model.name": "chain",
        "model.n_links": 3, "refine.levels": 1, "solver.dt": 0.1, "output": "x.parquet",
        "classifier.growth_tol": 1e-3,
    }  # fmt: skip


def test_bad_overrides_and_configs_are_config_errors(quick):
    with pytest.raises(ConfigError, match="mu"):
        pipeline.sweep(quick, in_memory=True, mu=-1.0)
    with pytest.raises(ConfigError, match="kapa"):
        pipeline.sweep(quick, in_memory=True, kapa=1.0)
    with pytest.raises(TypeError):
        pipeline.sweep(42, in_memory=True)


@pytest.mark.slow  # > 1.5 s: the default run stays under 2 min on the 2-core machine
def test_simulate_in_memory_matches_the_written_point(tmp_path):
    memory = pipeline.simulate(lam=1.0, mu=0.5, q0=[0.02, 0.01], t_end=100)
    assert isinstance(memory, Simulation) and memory.paths == ()
    # lam 1 < lam_cr(0.5) = 41/28 + 0.125: a damped run below the boundary decays.
    assert memory.label == "stable" and memory.summary["q1_0"] == 0.02
    assert list(memory.trajectory.columns) == ["t", "q1", "q2", "v1", "v2"]
    assert memory.trajectory["q1"].iloc[0] == 0.02 and memory.trajectory["t"].iloc[0] == 0.0
    written = pipeline.simulate(lam=1.0, mu=0.5, q0=[0.02, 0.01], t_end=100, out=tmp_path)
    assert sorted(p.suffix for p in written.paths) == [".parquet", ".png"]
    assert written.summary == memory.summary
    pd.testing.assert_frame_equal(written.trajectory, memory.trajectory)
    assert memory.chart().axes  # a matplotlib Figure


def test_simulate_out_keeps_a_foreign_file_at_the_points_name(tmp_path, monkeypatch):
    import pipeline.study.single
    from pipeline.api import point_config, point_files
    from pipeline.study.store import OutputPathError

    monkeypatch.setattr(pipeline.study.single, "simulate_point", lambda *a, **k: pytest.fail("ran before the check"))
    trajectory, figure = point_files(point_config({}, {"lam": 4.0, "mu": 2.0}, {}, {}), tmp_path)
    assert (trajectory.name, figure.name) == ("ziegler-cubic_lam4_mu2.parquet", "ziegler-cubic_lam4_mu2.png")
    figure.write_text("keep me")
    with pytest.raises(OutputPathError, match="exists and is not an earlier figure"):
        pipeline.simulate(lam=4.0, mu=2.0, out=tmp_path)
    assert [p.name for p in tmp_path.iterdir()] == [figure.name] and figure.read_text() == "keep me"


def test_simulate_refuses_bad_values():
    with pytest.raises(ConfigError, match="q0"):
        pipeline.simulate(q0=[0.1, 0.2, 0.3])
    with pytest.raises(ConfigError):
        pipeline.simulate(mu=-1.0)


def test_boundary_is_the_closed_form():
    mu = np.array([0.0, 0.1, 1.0, 2.0])
    table = pipeline.boundary(mu=mu)
    expected = [UNDAMPED, *(VANISHING + m**2 / 2 for m in mu[1:])]
    np.testing.assert_allclose(table["lam_cr"], expected, rtol=1e-9)
    assert list(table["kind"]) == ["flutter"] * 4 and list(table["mu"]) == list(mu)
    np.testing.assert_allclose(table["p_cr"], 4 * table["lam_cr"])
    limit = pipeline.boundary(limit=True)
    assert limit["lam_0"].item() == pytest.approx(VANISHING, rel=1e-9)
    with pytest.raises(TypeError, match="lam"):
        pipeline.boundary(lam=1.0)
    with pytest.raises(TypeError, match="allowed"):
        pipeline.boundary(eta=0.1)  # a chain parameter, not ziegler's


def test_boundary_defaults_to_the_undamped_column_as_the_command_line():
    """Without mu (and without limit) boundary takes mu = 0, the undamped column
    (BOUNDARY_DEFAULTS, the CLI's documented default), not the model's mu = 0.1:
    Ziegler's 7/2 - sqrt 2; the mu column says so."""
    table = pipeline.boundary()
    assert table["lam_cr"].item() == pytest.approx(UNDAMPED, rel=1e-9) and table["mu"].tolist() == [0.0]
    damped = pipeline.boundary(mu=0.1)  # given: the damped load 41/28 + mu^2 / 2
    assert damped["lam_cr"].item() == pytest.approx(VANISHING + 0.005, rel=1e-9)


def test_boundary_columns_follow_the_model_and_the_limit_has_a_kind():
    """Parameter columns in the model's order (mu before gamma, whatever the keyword
    order); self-weight gamma 0.3 buckles the unloaded column: lam_stable = 5 - 3 gamma
    - 1/gamma (README). The limit's table says the kind of its load too."""
    table = pipeline.boundary(gamma=0.3, mu=0.5)
    assert list(table.columns[:2]) == ["mu", "gamma"]
    assert table["lam_stable"].item() == pytest.approx(5 - 0.9 - 1 / 0.3, rel=1e-9)
    assert table["below"].item() == "divergence" and table["kind"].item() == "flutter"
    limit = pipeline.boundary(beta=[0.1, 1.0], limit=True)
    assert list(limit.columns) == ["beta", "lam_0", "p_0", "error", "kind"]
    assert limit["kind"].tolist() == ["flutter", "flutter"]


@pytest.mark.parametrize(
    ("values", "key", "text"),
    [({"mu": -1.0}, "mu", "-1 is outside its range"), ({"mu": [1.0, 2.0], "beta": [1.0, 2.0, 3.0]}, "mu, beta",
     "equal lengths"), ({"mu": 0.0, "limit": True}, "limit", "direction (mu) is zero")],
)  # fmt: skip
def test_boundary_refuses_bad_values_naming_the_key(values, key, text):
    with pytest.raises(ConfigError) as info:
        pipeline.boundary(**values)
    assert info.value.key == key and text in str(info.value) and "allowed: " in str(info.value)


def test_an_unknown_boundary_parameter_is_a_type_error_with_its_name():
    from pipeline.api import UnknownParameterError

    with pytest.raises(UnknownParameterError) as info:
        pipeline.boundary(eta=0.1)
    assert isinstance(info.value, TypeError) and info.value.name == "eta" and "mu" in info.value.allowed


@pytest.mark.slow
def test_a_study_draws_its_charts(memory):
    from matplotlib.figure import Figure

    study = memory[0]
    figures = study.charts(references=False)
    assert list(figures)[0] == "stability" and all(isinstance(f, Figure) for f in figures.values())
    assert isinstance(study.chart(column="growth_rate"), Figure)
    with pytest.raises(ValueError, match="allowed"):
        study.chart("no-such-chart", column="growth_rate")


def test_an_in_memory_sweep_refines_too(quick):
    """refine.levels 1 on 3 x 3: the four corners run; where they agree the other five
    points are inferred (every point of this patch lies below lam_cr, so they agree)."""
    quick.update(grid={"lam": {"values": [1.0, 1.1, 1.2]}, "mu": {"values": [0.5, 0.75, 1.0]}}, refine={"levels": 1})
    study = pipeline.sweep(quick, in_memory=True)
    assert len(study.frame) == 9 and list(study.frame["point"]) == list(range(9))
    assert int(study.frame["inferred"].sum()) == 5 and set(study.frame["label"]) == {"stable"}


def test_simulate_runs_a_sweeps_engine_by_default():
    """pipeline.simulate's engine defaults to a sweep's (SOLVER_DEFAULTS: auto)."""
    import inspect

    from pipeline.study.config import SOLVER_DEFAULTS

    assert inspect.signature(pipeline.simulate).parameters["engine"].default == SOLVER_DEFAULTS["engine"]


def test_boundary_broadcasts_like_numpy_and_refuses_non_real_values():
    """A (2, 1) mu against a (3,) c gives the 6 points of numpy broadcasting (review 52:
    flattening first refused it); each row's lam_cr is 41/28 + mu^2 / (2 c) (model.md).
    Booleans and complex numbers are not parameter values."""
    import numpy as np

    from pipeline.study.config import ConfigError

    table = pipeline.boundary(mu=np.array([[0.1], [1.0]]), c=np.array([1.0, 2.0, 4.0]))
    assert len(table) == 6
    expected = 41 / 28 + table["mu"] ** 2 / (2 * table["c"])
    np.testing.assert_allclose(table["lam_cr"], expected, rtol=1e-9)
    for bad in (True, 1j, "1"):
        with pytest.raises(ConfigError, match="mu: is not a real number"):
            pipeline.boundary(mu=bad)


#: Points of every kind of boundary row: undamped, damped, unresolved damping (below
#: RESOLVED_DAMPING), a column buckled by its weight and restabilised, one never stable.
BATCH_MU = [0.0, 0.5, 1e-12, 0.5, 0.0, 2.0, 0.5, 1.0]
BATCH_GAMMA = [0.0, 0.0, 0.0, 0.3, 0.3, 0.0, 5.0, 0.0]


def _same_table(a: pd.DataFrame, b: pd.DataFrame) -> None:
    """The same columns in the same order, of the same dtypes, bit for bit (NaN too)."""
    assert list(a.columns) == list(b.columns) and list(a.dtypes) == list(b.dtypes)
    for name in a.columns:
        left, right = a[name].to_numpy(), b[name].to_numpy()
        if left.dtype.kind == "f":
            assert left.tobytes() == right.tobytes(), name
        else:
            assert list(left) == list(right), name


def test_boundary_in_batches_is_the_table_of_one_call(monkeypatch):
    """A long list is evaluated BOUNDARY_BATCH points at a time (its memory bounded);
    cut into batches of 3 (and of 1) the table is bit for bit the one of a single call,
    with and without limit, and each search saw at most a batch of points."""
    import pipeline.analysis.linear as linear
    from pipeline import api

    sizes: list[int] = []
    search = linear.stability_window

    def counted(model, lam_max=None, **fixed):
        sizes.append(len(np.atleast_1d(fixed["mu"])))
        return search(model, lam_max, **fixed)

    monkeypatch.setattr(linear, "stability_window", counted)
    whole = pipeline.boundary(mu=BATCH_MU, gamma=BATCH_GAMMA)
    assert sizes == [len(BATCH_MU)]  # shorter than a batch: one call, as before
    assert set(whole["kind"]) == {"flutter", "unresolved", "none"} and "divergence" in set(whole["below"])
    damped = (whole["mu"] >= 0.5) & (whole["gamma"] == 0)
    expected = VANISHING + whole["mu"][damped] ** 2 / 2  # 41/28 + mu^2 / (2 c), c = 1 (model.md)
    np.testing.assert_allclose(whole["lam_cr"][damped], expected, rtol=1e-9)
    for batch in (3, 1):
        sizes.clear()
        monkeypatch.setattr(api, "BOUNDARY_BATCH", batch)
        _same_table(pipeline.boundary(mu=BATCH_MU, gamma=BATCH_GAMMA), whole)
        assert max(sizes) == batch and sum(sizes) == len(BATCH_MU)
    monkeypatch.setattr(api, "BOUNDARY_BATCH", 10**6)
    limit = pipeline.boundary(beta=[0.1, 1.0, 10.0], mu=[1.0, 0.5, 1.0], limit=True)
    monkeypatch.setattr(api, "BOUNDARY_BATCH", 2)
    _same_table(pipeline.boundary(beta=[0.1, 1.0, 10.0], mu=[1.0, 0.5, 1.0], limit=True), limit)


def test_boundary_batches_shrink_as_the_memory_per_point_grows():
    """BOUNDARY_BATCH points of two degrees of freedom; N of them take 4 / N^2 of it
    (the search's matrices are N x N), never fewer than one; no values, one point."""
    from pipeline import api
    from pipeline.models import get_model

    assert api.boundary_batch(get_model("ziegler", "cubic")) == api.BOUNDARY_BATCH
    assert api.boundary_batch(get_model("chain", "cubic", 4)) == api.BOUNDARY_BATCH // 4
    assert api.boundary_batch(get_model("chain", "cubic", 40)) == max(1, api.BOUNDARY_BATCH // 400)
    calls: list[dict] = []
    assert api.in_batches({}, 1, lambda points: calls.append(points) or {"x": np.zeros(1)})["x"].shape == (1,)
    assert calls == [{}]
    halves = api.in_batches({"a": np.arange(5.0)}, 2, lambda points: {"twice": 2 * points["a"]})
    assert list(halves["twice"]) == [0.0, 2.0, 4.0, 6.0, 8.0]
