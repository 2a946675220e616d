"""Tests of pipeline.study.config: every bad-input class gives a one-line ConfigError naming
the file, the key and what is allowed; valid input resolves as documented."""

from __future__ import annotations

import copy
import math
import pickle
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.classification.classify import Thresholds
from pipeline.models import get_model
from pipeline.study.config import (
    AXIS_NAMES,
    MAX_POINTS,
    ConfigError,
    ModelChoice,
    SweepConfig,
    _StrictLoader,  # the bounded loader itself
    axis_names,
    config_from_dict,
    load_config,
)

ROOT = Path(__file__).resolve().parents[1]
SOURCE = "study.yaml"


def base(**sections: object) -> dict:
    """A small valid config, with top-level sections replaced by ``sections``."""
    data: dict = {
        "grid": {"lam": {"start": 0.5, "stop": 5.0, "num": 4}, "mu": {"values": [0.1, 2.0]}},
        "solver": {"t_end": 100},
    }
    data.update(sections)
    return data


def error_for(data: object, overrides: dict | None = None) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        config_from_dict(data, source=SOURCE, overrides=overrides)
    return info.value


def assert_message(err: ConfigError, key: str, *fragments: str) -> None:
    """One line, starting '<file>: <key>:', with an 'allowed:' part and the fragments."""
    message = str(err)
    assert len(message.splitlines()) == 1, message
    assert message.startswith(f"{SOURCE}: {key}: "), message
    assert "; allowed: " in message, message
    for fragment in fragments:
        assert fragment in message, (fragment, message)


# --- bad input, one class per test ----------------------------------------------------


@pytest.mark.parametrize(
    ("data", "key", "suggestion"),
    [
        ({**base(), "solvr": {}}, "solvr", "did you mean 'solver'?"),
        (base(solver={"t_ned": 5}), "solver.t_ned", "did you mean 't_end'?"),
        (base(grid={"lamb": {"values": [1]}}), "grid.lamb", "did you mean 'lam'?"),
        (base(parameters={"kapa": 2}), "parameters.kapa", "did you mean 'kappa'?"),
        (base(grid={"lam": {"start": 0, "stop": 1, "nun": 3}}), "grid.lam.nun", "did you mean 'num'?"),
        (base(classifier={"growth_tl": 1e-3}), "classifier.growth_tl", "did you mean 'growth_tol'?"),
        (base(run={"backend": "lokky"}), "run.backend", "did you mean 'loky'?"),
    ],
)
def test_unknown_key_suggests_the_closest(data: dict, key: str, suggestion: str) -> None:
    assert_message(error_for(data), key, suggestion, "allowed: ")


@pytest.mark.parametrize(
    ("data", "key", "allowed"),
    [
        (base(solver={"t_end": "soon"}), "solver.t_end", "a finite number > 0"),
        (base(solver={"t_end": True}), "solver.t_end", "a finite number > 0"),
        (base(run={"chunk_size": 2.5}), "run.chunk_size", "an integer >= 1"),
        (base(run={"n_jobs": "2"}), "run.n_jobs", "-1 for all cores"),
        (base(grid={"lam": {"start": 0, "stop": 1, "num": 3.0}}), "grid.lam.num", "an integer >= 1"),
        (base(grid={"lam": [1, 2, 3]}), "grid.lam", "{values: [...]}"),
        (base(solver=[1, 2]), "solver", "t_end"),
        (base(study="my study"), "study", "letters, digits"),
        (base(output=3), "output", "path"),
        ([1, 2, 3], "<top level>", "a mapping"),
    ],
)
def test_wrong_type(data: object, key: str, allowed: str) -> None:
    assert_message(error_for(data), key, allowed)


@pytest.mark.parametrize(
    ("data", "key", "allowed"),
    [
        (base(grid={"c": {"values": [0.5, 1, 0]}}), "grid.c.values[2]", "a finite number > 0"),
        (base(grid={"mu": {"start": -1, "stop": 1, "num": 3}}), "grid.mu.start", "a finite number >= 0"),
        (base(grid={"mu": {"start": 0, "stop": 1, "num": 3, "scale": "log"}}), "grid.mu.start", "> 0"),
        (base(grid={"lam": {"start": 0, "stop": 1, "num": 0}}), "grid.lam.num", "an integer >= 1"),
        (base(parameters={"kappa": 0}), "parameters.kappa", "a finite number > 0"),
        (base(solver={"t_end": 100, "t_max": 50}), "solver.t_max", ">= t_end (100)"),
        (base(solver={"dt": 0}), "solver.dt", "'auto' or a finite number > 0"),
        (base(solver={"escape_radius": -2.5}), "solver.escape_radius", "> 0"),
        (base(solver={"escape_radius": 1e9}), "solver.escape_radius", "<= 1e+06"),
        (base(solver={"model": "quintic"}), "solver.model", "cubic"),
        (base(run={"n_jobs": 0}), "run.n_jobs", "-1 for all cores"),
        (base(refine={"levels": -1}), "refine.levels", "exactly 2 grid axes"),
        (
            base(grid={"lam": {"values": [1, 2]}}, refine={"levels": 2}),
            "refine.levels",
            "exactly 2 grid axes",
        ),
        (
            base(grid={"lam": {"values": [1, 2]}, "mu": {"values": [0.1]}}, refine={"levels": 1}),
            "refine.levels",
            "at least 2 points",
        ),
        (base(run={"backend": "loky", "scheduler": "tcp://127.0.0.1:8786"}), "run.scheduler", "backend dask"),
    ],
)
def test_out_of_range(data: dict, key: str, allowed: str) -> None:
    assert_message(error_for(data), key, allowed)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "nan", "-inf", 10**400])
@pytest.mark.parametrize("where", ["solver.t_end", "parameters.kappa", "initial.q1_0", "grid.lam.values[1]"])
def test_non_finite_is_refused_everywhere(where: str, bad: object) -> None:
    if where.startswith("grid"):
        data = base(grid={"lam": {"values": [1.0, bad]}})
    else:
        section, name = where.split(".")
        data = base(**{section: {name: bad}})
    problem = "must be a number, not a string" if isinstance(bad, str) else "must be finite"  # quoted 'nan': text
    if isinstance(bad, int):  # a whole number beyond the largest float: finite, too large
        problem = "is too large, beyond the float range"
    assert_message(error_for(data), where, problem, "a finite number")


@pytest.mark.parametrize("grid", [None, {}, "missing"])
def test_empty_grid(grid: object) -> None:
    data = base(grid=grid)
    if grid == "missing":
        del data["grid"]
    assert_message(error_for(data), "grid", "no grid axes", "lam, mu")


def test_empty_file_reports_the_missing_grid(tmp_path: Path) -> None:
    path = tmp_path / "empty.yaml"
    path.write_text("# nothing yet\n")
    with pytest.raises(ConfigError, match=r"empty\.yaml: grid: no grid axes"):
        load_config(path)


@pytest.mark.parametrize(("section", "name"), [("parameters", "mu"), ("initial", "q1_0")])
def test_name_both_axis_and_fixed(section: str, name: str) -> None:
    data = base(**{section: {name: 0.5}})
    data["grid"][name] = {"values": [0.1, 0.2]}
    assert_message(error_for(data), f"{section}.{name}", f"grid.{name}", "not both")


@pytest.mark.parametrize(
    "spec",
    [
        {"start": 0.5, "values": [1, 2]},
        {"start": 0.5, "stop": 1.0},
        {"values": [1, 2], "scale": "log"},
        {"values": []},
        {"values": 3},
        {"start": 0.0, "stop": 1.0, "num": 3, "values": [0.0, 0.4, 1.0]},
        {"start": 0.5, "stop": 1.0, "num": 3, "scale": "geometric"},
    ],
)
def test_bad_axis_spec_form(spec: dict) -> None:
    err = error_for(base(grid={"lam": spec}))
    assert err.key.startswith("grid.lam"), str(err)
    assert_message(err, err.key)
    assert "{values: [...]}" in err.allowed or "linear" in err.allowed, str(err)


def test_too_large_grid_is_refused_before_allocating() -> None:
    grid = {"lam": {"start": 0, "stop": 1, "num": 5000}, "mu": {"start": 0, "stop": 1, "num": 5000}}
    assert_message(error_for(base(grid=grid)), "grid", "25000000 points", "too large for memory", "20000000")
    huge = {"lam": {"start": 0, "stop": 1, "num": 10**15}}
    assert_message(error_for(base(grid=huge)), "grid", "too large for memory", f"at most {MAX_POINTS}")


@pytest.mark.parametrize(
    ("thresholds", "key", "allowed"),
    [
        ({"settle_fraction": 1.5}, "classifier.settle_fraction", "must lie in (0, 1)"),
        ({"growth_tol": -1e-3}, "classifier.growth_tol", "must be finite and positive"),
        ({"min_windows": 2.5}, "classifier.min_windows", "an integer >= 1"),
        ({"min_windows": 0}, "classifier.min_windows", "an integer >= 1"),
        ({"decay_ratio": "nan"}, "classifier.decay_ratio", "a finite number"),
    ],
)
def test_bad_threshold(thresholds: dict, key: str, allowed: str) -> None:
    assert_message(error_for(base(classifier=thresholds)), key, allowed)


@pytest.mark.parametrize("name", [f.name for f in fields(Thresholds)])
def test_every_threshold_is_checked_at_its_key(name: str) -> None:
    assert_message(error_for(base(classifier={name: -1})), f"classifier.{name}", "allowed: ")


@pytest.mark.parametrize(
    ("overrides", "key", "fragment"),
    [
        ({"solver.t_end": -1}, "solver.t_end", "from override solver.t_end=-1"),
        ({"solver.t_edn": 5}, "solver.t_edn", "did you mean 't_end'?"),
        ({"run.n_jobs": 0}, "run.n_jobs", "from override"),
        ({"solver..t_end": 5}, "<overrides>", "dotted keys"),
        ({"solver.t_end.x": 5}, "solver.t_end", "must be a mapping"),
    ],
)
def test_bad_override(overrides: dict, key: str, fragment: str) -> None:
    assert_message(error_for(base(), overrides), key, fragment)


def test_override_errors_name_the_file(tmp_path: Path) -> None:
    path = tmp_path / "lm.yaml"
    path.write_text(yaml.safe_dump(base()))
    with pytest.raises(ConfigError) as info:
        load_config(path, {"solver.dt": -0.1})
    assert str(info.value).startswith(f"{path}: solver.dt: "), str(info.value)


def test_missing_file_and_yaml_syntax(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(tmp_path / "nope.yaml")
    message = str(info.value)
    assert len(message.splitlines()) == 1 and "nope.yaml: <file>: cannot read it" in message
    broken = tmp_path / "broken.yaml"
    broken.write_text("grid:\n  lam: {values: [1, 2]\nsolver: {t_end: 1}\n")
    with pytest.raises(ConfigError) as info:
        load_config(broken)
    message = str(info.value)
    assert len(message.splitlines()) == 1, message
    assert message.startswith(f"{broken}: line ") and "column" in message and "invalid YAML" in message


def test_duplicate_yaml_keys_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "dup.yaml"
    path.write_text("grid:\n  lam: {values: [1]}\n  lam: {values: [2]}\n")
    with pytest.raises(ConfigError, match=r"dup\.yaml: line 3, column 3: invalid YAML: found duplicate key 'lam'"):
        load_config(path)


# --- valid input ----------------------------------------------------------------------


def test_defaults_and_resolution() -> None:
    cfg = config_from_dict(base(), source=SOURCE)
    assert cfg.source is None and cfg.study == "study" and cfg.description == ""
    assert [a.name for a in cfg.axes] == ["lam", "mu"] and cfg.shape == (4, 2) and cfg.n_points == 8
    assert cfg.axes[0].values == (0.5, 2.0, 3.5, 5.0) and cfg.axes[0].scale == "linear"
    assert cfg.axes[1].scale == "values"
    assert set(cfg.fixed) == set(AXIS_NAMES) - {"lam", "mu"} and cfg.fixed["c"] == 1.0
    assert cfg.solver.t_end == 100.0 and cfg.solver.t_max == 400.0 and cfg.solver.dt is None
    assert (cfg.run.chunk_size, cfg.run.n_jobs, cfg.run.backend, cfg.run.scheduler) == (1024, 1, "loky", None)
    assert cfg.refine.levels == 0 and cfg.classifier.min_windows == 4
    assert cfg.output == Path("results") / "study.parquet"


def test_numbers_as_ints_and_plain_exponents(tmp_path: Path) -> None:
    """A plain 1e2 in a file is a number (YAML 1.2; PyYAML's 1.1 reads it as a string)."""
    path = tmp_path / "e.yaml"
    path.write_text(
        "grid: {lam: {values: [1, 2]}}\nsolver: {t_end: 1e2, dt: 2.5e-2, max_steps: 2E6}\nparameters: {c: 2}\n"
    )
    cfg = load_config(path)
    assert cfg.solver.t_end == 100.0 and cfg.solver.dt == 0.025 and cfg.fixed["c"] == 2.0
    assert isinstance(cfg.fixed["c"], float) and cfg.solver.max_steps == 2_000_000


def test_dask_backend_with_and_without_scheduler() -> None:
    assert config_from_dict(base(run={"backend": "dask"})).run.scheduler is None
    cfg = config_from_dict(base(run={"backend": "dask", "scheduler": "tcp://127.0.0.1:8786", "n_jobs": -1}))
    assert cfg.run.scheduler == "tcp://127.0.0.1:8786" and cfg.run.n_jobs == -1


def test_log_axis_is_geometric() -> None:
    cfg = config_from_dict(base(grid={"mu": {"start": 0.01, "stop": 2.5, "num": 40, "scale": "log"}}))
    values = np.array(cfg.axes[0].values)
    assert values[0] == 0.01 and values[-1] == 2.5 and len(values) == 40
    ratios = values[1:] / values[:-1]
    np.testing.assert_allclose(ratios, ratios[0], rtol=1e-12)


def test_round_trip_keeps_the_fingerprint() -> None:
    data = base(
        grid={
            "lam": {"start": 0.5, "stop": 5, "num": 7},
            "mu": {"start": 0.01, "stop": 2.5, "num": 5, "scale": "log"},
        },
        parameters={"beta": 0.5},
        solver={"t_end": 50, "dt": 0.01, "model": "exact"},
        classifier={"growth_tol": 1e-3},
        refine={"levels": 2},
    )
    cfg = config_from_dict(data)
    again = config_from_dict(yaml.safe_load(cfg.to_yaml()))
    assert again.fingerprint() == cfg.fingerprint() and again == cfg


def test_fingerprint_ignores_run_and_output_but_not_solver() -> None:
    cfg = config_from_dict(base())
    same = cfg.with_overrides({"run.n_jobs": 4, "run.chunk_size": 7, "output": "elsewhere.parquet"})
    same = same.with_overrides({"description": "other words"})
    assert same.fingerprint() == cfg.fingerprint() and same.output == Path("elsewhere.parquet")
    assert cfg.with_overrides({"solver.t_end": 101}).fingerprint() != cfg.fingerprint()
    assert cfg.with_overrides({"classifier.growth_tol": 1e-4}).fingerprint() != cfg.fingerprint()


def test_overrides_rederive_defaults_and_skip_none() -> None:
    cfg = config_from_dict(base())
    longer = cfg.with_overrides({"solver.t_end": 1000, "solver.dt": None, "run.n_jobs": None})
    assert longer.solver.t_max == 4000.0 and longer.run.n_jobs == 1
    assert config_from_dict(base(solver={"dt": 0.1}), overrides={"solver.dt": "auto"}).solver.dt is None
    data = base()
    config_from_dict(data, overrides={"solver.t_end": 5, "grid.lam": {"values": [1]}})
    assert data == base()  # the caller's mapping is not modified


def test_config_is_hashable_and_picklable() -> None:
    cfg = config_from_dict(base())
    assert pickle.loads(pickle.dumps(cfg)) == cfg and hash(cfg) == hash(config_from_dict(base()))
    with pytest.raises(TypeError):
        cfg.fixed["c"] = 2.0  # type: ignore[index]
    err = error_for(base(solver={"t_end": 0}))
    assert str(pickle.loads(pickle.dumps(err))) == str(err)


def test_smoke_config_loads() -> None:
    cfg = load_config(ROOT / "configs" / "smoke.yaml")
    assert isinstance(cfg, SweepConfig) and cfg.study == "smoke" and "smoke" in cfg.description.lower()
    assert cfg.axes[0].values == (1.0, 4.0, 15.0) and cfg.axes[1].values == (0.1, 2.0)
    assert cfg.solver.t_end == 200.0 and cfg.run.chunk_size == 2 and cfg.run.n_jobs == 1
    assert cfg.output == Path("results") / "smoke.parquet" and cfg.source == ROOT / "configs" / "smoke.yaml"


# --- properties -----------------------------------------------------------------------

KEYS = st.sampled_from(
    ["grid", "solver", "run", "classifier", "parameters", "initial", "refine", "study", "output", "values"]
    + ["model", "name", "variant", "n_links", "chain", "eta", "q3_0"]
    + list(AXIS_NAMES)
    + ["start", "stop", "num", "scale", "t_end", "t_max", "dt", "n_jobs", "backend", "scheduler", "levels"]
)
SCALARS = (
    st.none()
    | st.booleans()
    | st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.sampled_from(["auto", "log", "linear", "1e-3", "nan", "dask", "", "x\ny", "tcp://h:1", "chain", "exact"])
    | st.text(max_size=8)
)
TREES = st.recursive(
    SCALARS,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(KEYS | st.text(max_size=6), inner, max_size=4),
    max_leaves=20,
)


VALID = {
    "study": "full",
    "description": "every section",
    "model": {"name": "ziegler", "variant": "cubic", "n_links": 2},
    "grid": {
        "lam": {"start": 0.5, "stop": 5.0, "num": 3},
        "mu": {"start": 0.01, "stop": 2.5, "num": 2, "scale": "log"},
    },
    "parameters": {"c": 1.0, "kappa": 1.0},
    "initial": {"q1_0": 0.01, "v2_0": 0},
    "solver": {
        "engine": "auto",
        "t_end": 400,
        "t_max": 1600,
        "dt": "auto",
        "escape_radius": 2.5,
    },
    "classifier": {"settle_fraction": 0.5, "min_windows": 4},
    "run": {"chunk_size": 1024, "n_jobs": 1, "backend": "loky", "scheduler": None},
    "refine": {"levels": 1},
    "output": "results/full.parquet",
}


@st.composite
def mutated_configs(draw: st.DrawFn) -> dict:
    """VALID with one to three entries, at any depth, replaced by random trees."""
    data = copy.deepcopy(VALID)
    for _ in range(draw(st.integers(1, 3))):
        node = data
        while True:
            key = draw(st.sampled_from(list(node)) | KEYS) if node else draw(KEYS)
            child = node.get(key)
            if isinstance(child, dict) and draw(st.booleans()):
                node = child
                continue
            node[key] = draw(TREES)
            break
    return data


def test_the_mutated_base_is_valid() -> None:
    assert config_from_dict(VALID).n_points == 6


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=mutated_configs() | st.dictionaries(KEYS, TREES, max_size=6) | TREES)
def test_random_input_loads_or_raises_config_error(data: object) -> None:
    try:
        cfg = config_from_dict(data, source=SOURCE)
    except ConfigError as err:
        assert len(str(err).splitlines()) == 1 and str(err).startswith(f"{SOURCE}: ")
    else:
        assert cfg.n_points >= 1 and all(len(axis.values) >= 1 for axis in cfg.axes)
        assert config_from_dict(yaml.safe_load(cfg.to_yaml())).fingerprint() == cfg.fingerprint()


FINITE = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)  # lam's range


@settings(max_examples=200, deadline=None)
@given(start=FINITE, stop=FINITE, num=st.integers(1, 500))
def test_linear_axis_has_num_finite_values_between_its_ends(start: float, stop: float, num: int) -> None:
    try:
        cfg = config_from_dict({"grid": {"lam": {"start": start, "stop": stop, "num": num}}})
    except ConfigError as err:  # the only refusal: a span too small for num distinct values
        span = abs(stop - start)
        assert "repeats" in str(err) and num > 1 and span <= 1e-6 * max(abs(start), abs(stop), 1.0) * num
        return
    values = np.array(cfg.axes[0].values)
    assert values.shape == (num,) and np.all(np.isfinite(values))
    assert np.all(values >= min(start, stop)) and np.all(values <= max(start, stop))
    assert values[0] == start


def test_default_study_comes_from_the_file_name(tmp_path: Path) -> None:
    good = tmp_path / "lam_mu.v2.yaml"
    good.write_text(yaml.safe_dump(base()))
    cfg = load_config(good)
    assert cfg.study == "lam_mu.v2" and cfg.output == Path("results") / "lam_mu.v2.parquet"
    bad = tmp_path / "my study.yaml"
    bad.write_text(yaml.safe_dump(base()))
    with pytest.raises(ConfigError, match=r"study: bad study name 'my study' \(from the file name"):
        load_config(bad)
    assert load_config(bad, {"study": "mine"}).output == Path("results") / "my study.parquet"


# --- the model section ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("model", "key", "fragments"),
    [
        ({"name": "beck"}, "model.name", ("unknown value 'beck'", "allowed: ziegler, chain")),
        ({"name": "chian"}, "model.name", ("did you mean 'chain'?",)),
        ({"variant": "quintic"}, "model.variant", ("allowed: cubic, exact",)),
        ({"name": "chain", "n_links": 41}, "model.n_links", ("<= 40, got 41", "an integer from 1 to 40")),
        ({"name": "chain", "n_links": 0}, "model.n_links", (">= 1, got 0", "an integer from 1 to 40")),
        ({"name": "chain", "n_links": 2.5}, "model.n_links", ("must be an integer",)),
        ({"n_links": 3}, "model.n_links", ("<= 2, got 3", "allowed: 2 (model ziegler has a fixed number of links)")),
        ({"links": 3}, "model.links", ("did you mean 'n_links'?", "name, variant, n_links")),
        ("chain", "model", ("must be a mapping", "name, variant, n_links")),
    ],
)
def test_bad_model_section(model: object, key: str, fragments: tuple[str, ...]) -> None:
    assert_message(error_for(base(model=model)), key, *fragments)


def test_a_chain_parameter_with_ziegler_names_the_key_and_the_allowed_names() -> None:
    err = error_for(base(parameters={"eta": 0.1}))
    assert_message(err, "parameters.eta", "a parameter of model chain", "allowed: lam, mu, c, kappa, beta, gamma")
    err = error_for(base(grid={"tip_mass": {"values": [0.1, 1.0]}}))
    assert_message(err, "grid.tip_mass", "a parameter of model chain", "allowed: lam, mu, c, kappa, beta, gamma")
    err = error_for(base(initial={"q3_0": 0.1}))
    assert_message(err, "initial.q3_0", "model ziegler has 2 links", "allowed: q1_0, q2_0, v1_0, v2_0")
    err = error_for(base(model={"name": "chain", "n_links": 3}, initial={"q4_0": 0.1}))
    assert_message(err, "initial.q4_0", "model chain has 3 links", "q3_0", "v3_0")


def test_chain_parameters_are_range_checked_from_the_model() -> None:
    chain = {"name": "chain", "n_links": 3}
    assert_message(error_for(base(model=chain, parameters={"eta": -0.1})), "parameters.eta", "a finite number >= 0")
    err = error_for(base(model=chain, grid={"tip_mass": {"values": [0.5, -1]}}))
    assert_message(err, "grid.tip_mass.values[1]", ">= 0")


def test_chain_axes_over_an_initial_coordinate_and_any_parameter() -> None:
    cfg = config_from_dict(
        {
            "model": {"name": "chain", "n_links": 3, "variant": "exact"},
            "grid": {"q3_0": {"values": [0.01, 0.1]}, "eta": {"start": 0, "stop": 0.2, "num": 3}},
            "parameters": {"tip_mass": 0.25},
            "initial": {"v2_0": 0.5},
        }
    )
    model = get_model("chain", "exact", 3)
    assert cfg.model == ModelChoice("chain", "exact", 3) and cfg.model.resolve() is model
    assert [a.name for a in cfg.axes] == ["q3_0", "eta"] and cfg.axes[1].values == (0.0, 0.1, 0.2)
    assert set(cfg.fixed) == set(axis_names(model)) - {"q3_0", "eta"}
    assert cfg.fixed["tip_mass"] == 0.25 and cfg.fixed["v2_0"] == 0.5 and cfg.fixed["q2_0"] == 0.01
    assert cfg.fixed["tip_inertia"] == 0.0 and cfg.fixed["v3_0"] == 0.0
    resolved = cfg.to_dict()
    assert resolved["model"] == {"name": "chain", "variant": "exact", "n_links": 3}
    assert list(resolved)[:3] == ["study", "description", "model"]
    assert list(resolved["parameters"]) == [n for n in model.parameter_names if n != "eta"]
    assert list(resolved["initial"]) == [n for n in model.initial_names if n != "q3_0"]
    again = config_from_dict(yaml.safe_load(cfg.to_yaml()))
    assert again == cfg and again.fingerprint() == cfg.fingerprint()


def test_model_defaults() -> None:
    cfg = config_from_dict(base())
    assert cfg.model == ModelChoice("ziegler", "cubic", 2) and cfg.model.resolve().key == get_model().key
    chain = config_from_dict(base(model={"name": "chain"}))
    assert chain.model == ModelChoice("chain", "cubic", 5) and ModelChoice("chain").n_links == 5
    assert set(chain.fixed) == set(axis_names(get_model("chain", n_links=5))) - {"lam", "mu"}
    assert config_from_dict(base(model={"name": None, "variant": None})).model == cfg.model
    assert pickle.loads(pickle.dumps(chain)) == chain


def test_the_model_enters_the_fingerprint() -> None:
    prints = {
        config_from_dict(base(model=model)).fingerprint()
        for model in ({}, {"variant": "exact"}, {"name": "chain"}, {"name": "chain", "n_links": 3})
    }
    assert len(prints) == 4
    assert config_from_dict(base()).fingerprint() == config_from_dict(base(model={"n_links": 2})).fingerprint()


def test_legacy_solver_model_is_the_variant() -> None:
    legacy = config_from_dict(base(solver={"t_end": 100, "model": "exact"}))
    assert legacy.model == ModelChoice("ziegler", "exact", 2) and not hasattr(legacy.solver, "model")
    same = config_from_dict(base(model={"variant": "exact"}, solver={"t_end": 100, "model": "exact"}))
    assert same == legacy and same.fingerprint() == legacy.fingerprint()
    assert legacy.fingerprint() == config_from_dict(base(model={"variant": "exact"})).fingerprint()
    assert "model" not in legacy.to_dict()["solver"] and legacy.to_dict()["model"]["variant"] == "exact"
    err = error_for(base(model={"variant": "cubic"}, solver={"model": "exact"}))
    assert_message(err, "solver.model", "'exact' conflicts with model.variant 'cubic'", "legacy spelling")
    # an override of either spelling replaces the file's other one
    assert legacy.with_overrides({"model.variant": "cubic"}).model.variant == "cubic"
    modern = config_from_dict(base(model={"variant": "exact"}))
    assert modern.with_overrides({"solver.model": "cubic"}).model.variant == "cubic"


def test_range_axes_hold_the_values_as_written() -> None:
    cfg = config_from_dict(base(grid={"mu": {"start": 0.0, "stop": 2.5, "num": 51}}))
    values = np.array(cfg.axes[0].values)
    assert 0.15 in cfg.axes[0].values and 0.35 in cfg.axes[0].values and (values == 0.15).sum() == 1
    np.testing.assert_allclose(values, np.linspace(0.0, 2.5, 51), rtol=1e-15, atol=1e-16)
    log = config_from_dict(base(grid={"beta": {"start": 0.01, "stop": 100, "num": 5, "scale": "log"}}))
    assert log.axes[0].values == (0.01, 0.1, 1.0, 10.0, 100.0)


# herrmann_jong is the verify check's; pfluger.yaml is no sweep (pipeline.study.pfluger_config reads it)
SHIPPED = sorted(p for p in (ROOT / "configs").glob("*.yaml") if p.name not in ("herrmann_jong.yaml", "pfluger.yaml"))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_config_loads_to_its_own_values(path: Path) -> None:
    """The file's axes and fixed values, resolved as written (numpy's grids to 1e-14)."""
    raw = yaml.safe_load(path.read_text())
    cfg = load_config(path)
    model = cfg.model.resolve()
    section = raw.get("model", {})
    variant = section.get("variant", raw.get("solver", {}).get("model", "cubic"))
    assert (cfg.model.name, cfg.model.variant) == (section.get("name", "ziegler"), variant)
    for axis, (name, spec) in zip(cfg.axes, raw["grid"].items(), strict=True):
        assert axis.name == name
        if "values" in spec:
            expected = np.array(spec["values"], float)
        else:
            make = np.geomspace if spec.get("scale") == "log" else np.linspace
            expected = make(float(spec["start"]), float(spec["stop"]), spec["num"])
        np.testing.assert_allclose(axis.values, expected, rtol=1e-14, atol=0)
    given = {**raw.get("parameters", {}), **raw.get("initial", {})}
    defaults = {**model.defaults, **model.initial_defaults}
    for name, value in cfg.fixed.items():
        assert value == float(given.get(name, defaults[name])), name


def test_a_model_of_ones_own_is_registered_from_the_config(tmp_path, monkeypatch):
    """model.module: the sweep imports and registers the user's model (docs/adding_a_model.md)."""
    import shutil
    from pathlib import Path

    from pipeline.models import REGISTRY, unregister_model
    from pipeline.study.config import config_from_dict

    shutil.copy(Path(__file__).parent / "models_example" / "pendulum.py", tmp_path / "my_pendulum.py")
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        config = config_from_dict(
            {
                "model": {"name": "pendulum", "variant": "exact", "module": "my_pendulum"},
                "grid": {"lam": {"values": [0.5, 1.0]}, "alpha": {"values": [0.2]}},
                "output": str(tmp_path / "p.parquet"),
            }  # fmt: skip
        )
        assert "pendulum" in REGISTRY
        model = config.model.resolve()
        assert model.key == "pendulum-exact" and {"alpha", "lam"} <= set(config.to_dict()["grid"])
        assert config.to_dict()["model"]["module"] == "my_pendulum"
    finally:
        unregister_model("pendulum")


@pytest.mark.parametrize(
    ("module", "problem"),
    [("no_such_module_here", "cannot register"), ("not a name", "not a module name"), (3, "not a module name")],
)
def test_a_bad_model_module_is_one_line(module, problem, tmp_path):
    from pipeline.study.config import ConfigError, config_from_dict

    with pytest.raises(ConfigError, match=f"model.module: {problem}") as error:
        config_from_dict({"model": {"name": "ziegler", "module": module}, "grid": {"lam": {"values": [1.0]}},
                          "output": str(tmp_path / "x.parquet")})  # fmt: skip
    assert "\n" not in str(error.value)


@pytest.mark.parametrize(
    ("dt", "problem"),
    [
        (5.0, "leaves fewer than 100 steps in t_end"),
        (1e-9, r"needs 4e\+11 steps up to t_max > solver.max_steps 2,000,000"),
    ],
)
def test_an_explicit_step_is_bounded_both_ways(dt, problem, tmp_path):
    """No run is unbounded, and none is a handful of steps (the attack's --dt 1e9
    labelled the paper's stable case flutter)."""
    from pipeline.study.config import ConfigError, config_from_dict

    with pytest.raises(ConfigError, match=f"solver.dt: .*{problem}; allowed: 'auto', or a step from"):
        config_from_dict({"grid": {"lam": {"values": [1.0]}}, "solver": {"t_end": 100, "dt": dt},
                          "output": str(tmp_path / "x.parquet")})  # fmt: skip


# --- issue 15: YAML that eats the machine, overflow-sized values, the step budget key ---


def _alias_bomb(levels: int = 9, width: int = 10) -> str:
    """The attack's billion laughs: ``levels`` levels of ``width`` aliases under
    description (about 380 bytes for 9 x 10; 10^9 strings once expanded)."""
    lines = ["grid: {lam: {values: [1]}}", "description: [&a0 [" + ",".join(["x"] * width) + "],"]
    for level in range(1, levels):
        lines.append(f"  &a{level} [" + ",".join([f"*a{level - 1}"] * width) + "],")
    return "\n".join(lines) + "]\n"


def test_an_alias_bomb_is_refused_before_it_is_expanded(tmp_path: Path) -> None:
    import tracemalloc

    path = tmp_path / "bomb.yaml"
    path.write_text(_alias_bomb())
    assert len(path.read_bytes()) < 500
    tracemalloc.start()
    try:
        with pytest.raises(ConfigError) as info:
            load_config(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    message = str(info.value)
    assert len(message.splitlines()) == 1 and len(message) < 400, message
    assert message.startswith(f"{path}: line ") and "aliases expanded" in message and "; allowed: " in message
    assert peak < 2 * 2**20, peak  # a few hundred nodes composed, not 1e9 (the attack passed 1.16 GB)


@pytest.mark.parametrize(
    "nested",
    [
        "[" * 250 + "]" * 250,
        "{a: " * 250 + "1" + "}" * 250,
        "".join(f"\n{'  ' * (i + 1)}k{i}:" for i in range(250)) + " 1",
        "".join(f"\n{'  ' * i}- " for i in range(1, 250)) + "1",
    ],
    ids=["flow-list", "flow-map", "block-map", "block-list"],
)
def test_deep_nesting_is_one_line_not_a_recursion_error(tmp_path: Path, nested: str) -> None:
    path = tmp_path / "deep.yaml"
    path.write_text(f"grid: {{lam: {{values: [1]}}}}\ndescription: {nested}\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert len(message.splitlines()) == 1 and "nested deeper than 32 levels" in message, message


def test_a_recursive_alias_and_a_huge_file_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "self.yaml"
    path.write_text("grid: {lam: {values: [1]}}\ndescription: &a [1, *a]\n")
    assert "recursive alias" in str(error_of_file(path))
    merges = ["grid: {lam: {values: [1]}}", "description:", "  - &m0 {a: 1, b: 2, c: 3, d: 4, e: 5}"]
    merges += [f"  - &m{k} {{<<: [{', '.join([f'*m{k - 1}'] * 10)}]}}" for k in range(1, 9)]
    path.write_text("\n".join(merges) + "\n")  # merge keys multiply like aliases: 10^8 pairs
    assert "aliases expanded" in str(error_of_file(path))
    big = tmp_path / "big.yaml"
    big.write_bytes(b"grid: {lam: {values: [1]}}\n" + b"#" * (17 * 2**20) + b"\n")
    assert "larger than 16 MiB" in str(error_of_file(big))


def error_of_file(path: Path) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert len(str(info.value).splitlines()) == 1
    return info.value


def test_legitimate_documents_are_far_inside_the_yaml_bounds(tmp_path: Path) -> None:
    """Anchors and aliases that a person writes still work, and so does a long list axis."""
    path = tmp_path / "ok.yaml"
    values = ", ".join(str(0.001 * i) for i in range(20_000))
    path.write_text(f"grid: {{lam: {{values: [{values}]}}, mu: &m {{values: [0.1, 0.2]}}}}\nparameters: {{}}\n")
    assert load_config(path).shape == (20_000, 2)
    aliased = tmp_path / "aliased.yaml"
    aliased.write_text("grid: {lam: &axis {start: 0, stop: 1, num: 3}, gamma: *axis}\n")
    assert load_config(aliased).shape == (3, 3)
    for shipped in sorted((ROOT / "configs").glob("*.yaml")):
        yaml.load(shipped.read_text(), Loader=_StrictLoader)  # noqa: S506 (a SafeLoader subclass)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(depth=st.integers(0, 400), opener=st.sampled_from(["[", "{a: ", "- "]), width=st.integers(1, 12))
def test_any_nesting_or_alias_fan_out_is_a_config_error_or_a_config(tmp_path: Path, depth: int, opener: str,
                                                                     width: int) -> None:  # fmt: skip
    closer = {"[": "]", "{a: ": "}", "- ": ""}[opener]
    if opener == "- ":
        nested = "".join(f"\n{'  ' * (i + 1)}- " for i in range(depth)) + "1"
    else:
        nested = opener * depth + "1" + closer * depth
    bomb = "[&b0 [" + ",".join(["x"] * width) + "]" + "".join(
        f", &b{i} [" + ",".join([f"*b{i - 1}"] * width) + "]" for i in range(1, 6)) + "]"  # fmt: skip
    path = tmp_path / "h.yaml"
    for text in (f"grid: {{lam: {{values: [1]}}}}\ndescription: {nested}\n",
                 f"grid: {{lam: {{values: [1]}}}}\ndescription: {bomb}\n"):  # fmt: skip
        path.write_text(text)
        try:
            load_config(path)
        except ConfigError as err:
            assert len(str(err).splitlines()) == 1 and len(str(err)) < 600


def test_an_error_message_never_formats_a_whole_value() -> None:
    from pipeline.study.config import _show

    bomb: object = ["x"] * 10
    for _ in range(9):  # 10^9 leaves, shared: repr() would never finish
        bomb = [bomb] * 10
    assert len(_show(bomb)) <= 60 and len(_show("y" * 10**7)) <= 60
    for data in (base(description=bomb), base(study=bomb), base(grid={"lam": {"values": bomb}}),
                 base(output=bomb), base(solver={"t_end": bomb}), {**base(), "x" * 10**6: 1}):  # fmt: skip
        message = str(error_for(data))
        assert len(message.splitlines()) == 1 and len(message) < 600, message[:200]


@pytest.mark.parametrize(
    ("data", "key", "allowed"),
    [
        (base(grid={"lam": {"values": [1e300, 1]}}), "grid.lam.values[0]", "a finite number >= -1e+06 and <= 1e+06"),
        (base(grid={"mu": {"start": 1, "stop": 1e7, "num": 3, "scale": "log"}}), "grid.mu.stop", "<= 1e+06"),
        (base(parameters={"c": 1e300}), "parameters.c", "a finite number > 0 and <= 1e+06"),
        (base(model={"name": "chain"}, parameters={"tip_mass": 1e300}), "parameters.tip_mass", "<= 1e+06"),
        (base(initial={"q1_0": 4.0}), "initial.q1_0", "a finite number >= -3.14159 and <= 3.14159"),
        (base(initial={"v2_0": -1e7}), "initial.v2_0", ">= -1e+06"),
        (base(initial={"q1_0": 1.0}, solver={"escape_radius": 0.5}), "initial.q1_0", "solver.escape_radius"),
        (base(grid={"q2_0": {"values": [0.1, -0.6]}}, solver={"escape_radius": 0.5}), "grid.q2_0", "escape_radius"),
        (base(solver={"t_end": 1e13}), "solver.t_end", "<= 1e+12"),
        (base(solver={"t_end": 100, "t_max": 1e300}), "solver.t_max", "<= 1e+12"),
        (base(solver={"max_steps": 10}), "solver.max_steps", "an integer from 100 to 1,000,000,000"),
        (base(solver={"max_steps": 2.5e6 + 0.5}), "solver.max_steps", "an integer"),
        (base(solver={"max_steps": "1e10"}), "solver.max_steps", "an integer from 100"),
        (base(solver={"max_steps": True}), "solver.max_steps", "an integer"),
    ],
)
def test_overflow_sized_values_are_refused_by_range(data: dict, key: str, allowed: str) -> None:
    assert_message(error_for(data), key, allowed)


def test_max_steps_is_read_kept_and_in_the_fingerprint() -> None:
    """It bounds how far solver.growth_times extends undecided runs: it can change numbers."""
    cfg = config_from_dict(base())
    assert cfg.solver.max_steps == 2_000_000 and cfg.to_dict()["solver"]["max_steps"] == 2_000_000
    more = config_from_dict(base(solver={"t_end": 100, "max_steps": 5e6}))  # a float of integral value
    assert more.solver.max_steps == 5_000_000 and more.fingerprint() != cfg.fingerprint()
    assert config_from_dict(more.to_dict()) == more
    # The explicit-step bound follows it: 1e-4 s up to t_max 400 s is 4e6 steps.
    assert_message(error_for(base(solver={"t_end": 100, "dt": 1e-4})), "solver.dt", "> solver.max_steps 2,000,000")
    assert config_from_dict(base(solver={"t_end": 100, "dt": 1e-4, "max_steps": 4_000_000})).solver.dt == 1e-4


def _spec_ranges() -> list[tuple[str, str]]:
    return [(model, spec.name) for model in ("ziegler", "chain") for spec in get_model(model).parameters]


@settings(max_examples=300, deadline=None)
@given(which=st.sampled_from(_spec_ranges()),
       value=st.one_of(st.floats(allow_nan=False, allow_infinity=False), st.floats(-2e6, 2e6)))  # fmt: skip
def test_the_config_accepts_exactly_what_the_parameter_spec_admits(which: tuple[str, str], value: float) -> None:
    model, name = which
    spec = get_model(model).spec(name)
    data = {"model": {"name": model}, "grid": {"lam" if name != "lam" else "mu": {"values": [0.1]}},
            "parameters": {name: value}}  # fmt: skip
    if spec.admits(value):
        assert config_from_dict(data).fixed[name] == value
    else:
        assert_message(error_for(data), f"parameters.{name}", spec.allowed())


def test_load_yaml_is_the_bounded_loader_for_yaml_given_elsewhere() -> None:
    from pipeline.study.config import YAMLTooLarge, load_yaml

    assert load_yaml("{values: [0.5, 1]}") == {"values": [0.5, 1]}
    with pytest.raises(YAMLTooLarge, match="aliases expanded"):
        load_yaml(_alias_bomb())
    with pytest.raises(YAMLTooLarge, match="nested deeper"):
        load_yaml("[" * 100 + "]" * 100)
    with pytest.raises(yaml.YAMLError, match="duplicate key"):
        load_yaml("{a: 1, a: 2}")


def test_certify_is_a_flag() -> None:
    assert config_from_dict(base()).solver.certify is True
    assert config_from_dict(base(solver={"certify": False})).solver.certify is False
    assert_message(error_for(base(solver={"certify": "yes"})), "solver.certify", "true or false")


# --- linked initial axes: initial.along with grid.amplitude ---------------------------


def along(direction: object = "critical_mode", amplitude: object = None, **initial: object) -> dict:
    """base() with a lam x amplitude grid along ``direction`` (mu = 0.1: a flutter boundary)."""
    grid = {"lam": {"values": [1.0, 2.0]}, "amplitude": amplitude or {"start": 0.01, "stop": 1.5, "num": 3}}
    return base(grid=grid, initial={"along": {"direction": direction}, **initial}, parameters={"mu": 0.1})


def test_along_resolves_and_round_trips():
    cfg = config_from_dict(along())
    assert [a.name for a in cfg.axes] == ["lam", "amplitude"]
    assert cfg.along.direction == "critical_mode" and cfg.along.velocity == "mode"
    assert not {"q1_0", "q2_0", "v1_0", "v2_0"} & set(cfg.fixed)  # set by the amplitude, not fixed
    again = config_from_dict(cfg.to_dict())
    assert again == cfg and again.fingerprint() == cfg.fingerprint()
    stated = config_from_dict(along([2.0, -1.0], v1_0=0.5))
    assert stated.along.direction == (1.0, -0.5) and stated.along.velocity == "initial"
    assert stated.fixed["v1_0"] == 0.5 and "q1_0" not in stated.fixed
    fingerprints = {c.fingerprint() for c in (cfg, stated, config_from_dict(along("least_damped_mode")))}
    assert len(fingerprints) == 3  # the direction enters the cache key
    one = config_from_dict(base(grid={"lam": {"values": [1.0, 2.0]}},
                                initial={"along": {"direction": [0.0, 1.0], "amplitude": 0.3}}))  # fmt: skip
    assert one.along.amplitude == 0.3 and config_from_dict(one.to_dict()) == one


def test_plain_configs_keep_their_fingerprint_and_have_no_along():
    cfg = config_from_dict(base())
    assert cfg.along is None and "along" not in cfg.to_dict()["initial"]


@pytest.mark.parametrize(
    ("data", "key", "fragments"),
    [
        (along([1.0]), "initial.along.direction", ("got 1 component,", "2 coordinates", "critical_mode")),
        (along([1.0, 2.0, 3.0]), "initial.along.direction", ("got 3 components",)),
        (along([0.0, 0.0]), "initial.along.direction", ("all zero",)),
        (along([1.0, "x"]), "initial.along.direction[1]", ("must be a number",)),
        (along([1.0, math.inf]), "initial.along.direction[1]", ("finite",)),
        (along("critical"), "initial.along.direction", ("did you mean 'critical_mode'?", "least_damped_mode")),
        (along(7), "initial.along.direction", ("got 7", "a list of 2 numbers")),
        (along(amplitude={"values": [0.1, 3.5]}), "grid.amplitude.values[1]", ("must be <= 3.14159",)),
        (along(amplitude={"values": [-0.1]}), "grid.amplitude.values[0]", ("must be >= 0",)),
        (
            {**along(amplitude={"values": [0.5, 1.0]}), "solver": {"t_end": 100, "escape_radius": 0.8}},
            "grid.amplitude",
            ("outside solver.escape_radius 0.8", "min(pi, solver.escape_radius) = 0.8"),
        ),
        (
            base(grid={"lam": {"values": [1.0]}, "amplitude": {"values": [0.1]}}),
            "grid.amplitude",
            ("needs a direction (initial.along)",),
        ),  # fmt: skip
        (along(q1_0=0.1), "initial.q1_0", ("also set by initial.along", "given both ways", "not both")),
        (along(v2_0=0.1), "initial.v2_0", ("velocity: mode", "given both ways")),
        (
            {**along(), "grid": {**along()["grid"], "q2_0": {"values": [0.1]}}},
            "grid.q2_0",
            ("also set by initial.along",),
        ),
        (
            along([1.0, 0.0], v1_0=0.1) | {"initial": {"along": {"direction": [1, 0], "velocity": "mode"}}},
            "initial.along.velocity",
            ("needs a mode's eigenvalue",),
        ),  # fmt: skip
        (base(initial={"along": {"direction": [1, 0]}}), "initial.along", ("no amplitude",)),
        (
            base(grid={"amplitude": {"values": [0.1]}}, initial={"along": {"direction": [1, 0], "amplitude": 0.2}}),
            "initial.along.amplitude",
            ("given both here and as grid.amplitude",),
        ),
        (
            base(grid={"amplitude": {"values": [0.1]}}, initial={"along": {"drection": "critical_mode"}}),
            "initial.along.drection",
            ("did you mean 'direction'?",),
        ),  # fmt: skip
        (
            base(grid={"amplitude": {"values": [0.1]}}, initial={"along": [1, 0]}),
            "initial.along",
            ("must be a mapping",),
        ),  # fmt: skip
        (
            base(
                model={"name": "chain", "n_links": 1},
                grid={"amplitude": {"values": [0.1]}},
                initial={"along": {"direction": "critical_mode"}},
            ),
            "initial.along.direction",
            ("no stability boundary", "least_damped_mode"),
        ),  # fmt: skip
    ],
)
def test_along_errors_name_file_key_and_allowed(data: dict, key: str, fragments: tuple[str, ...]) -> None:
    assert_message(error_for(data), key, *fragments)


def test_along_error_exits_2_from_the_command_line(tmp_path: Path, capsys) -> None:
    from pipeline.cli import main

    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(along([1.0, 0.0, 2.0])))
    assert main(["sweep", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{path}: initial.along.direction: got 3 components" in err[0], err


@pytest.mark.parametrize(
    "axis, phrase",
    [
        ({"values": [1.0, 1.0, 2.0]}, "1.0 repeats"),
        ({"values": [0.0, -0.0, 0.5]}, "repeats"),
        ({"start": 1.0, "stop": 1.0, "num": 3}, "1.0 repeats"),
    ],
)
def test_an_axis_lists_each_value_once(axis, phrase):
    """A repeated value would run one point twice and repeat an exported coordinate."""
    with pytest.raises(ConfigError, match=phrase):
        config_from_dict({"study": "x", "grid": {"mu": axis}}, source="x.yaml")


def test_critical_mode_over_too_many_parameter_points_is_refused_at_load():
    from pipeline.study.config import MAX_CRITICAL_CHECKS

    data = {
        "study": "x",
        "grid": {"mu": {"start": 0.1, "stop": 2.0, "num": MAX_CRITICAL_CHECKS + 1}, "amplitude": {"values": [0.1]}},
        "initial": {"along": {"direction": "critical_mode"}},
    }
    with pytest.raises(ConfigError, match="critical-load search per point"):
        config_from_dict(data, source="x.yaml")


# --- the hostile round of 2026-12-15: quoted numbers, null keys, a basins section in a sweep
@pytest.mark.parametrize(
    ("data", "key", "allowed"),
    [
        (base(solver={"t_end": "1500"}), "solver.t_end", "a finite number > 0"),
        (base(grid={"lam": {"start": 1, "stop": 2, "num": "50"}}), "grid.lam.num", "an integer >= 1"),
        (base(grid={"lam": {"values": [1.0, "2"]}}), "grid.lam.values[1]", "a finite number"),
        (base(parameters={"kappa": "0.5"}), "parameters.kappa", "a finite number"),
        (base(initial={"q1_0": "0.1"}), "initial.q1_0", "a finite number"),
        (base(solver={"t_end": 100, "max_steps": "5e6"}), "solver.max_steps", "an integer from 100"),
        (base(run={"chunk_size": "8"}), "run.chunk_size", "an integer"),
    ],
)
def test_quoted_numbers_are_refused(data: dict, key: str, allowed: str) -> None:
    """A quoted '50' is text in YAML: refused where a number is due, never read as one."""
    assert_message(error_for(data), key, "not a string", allowed)


def test_plain_exponents_are_numbers_and_quoted_ones_strings() -> None:
    from pipeline.study.config import load_yaml

    assert load_yaml("a: 1e6\nb: -2.5E-3\nc: .5e1\nd: '1e6'\ne: 1e\nf: e5\ng: 12\nh: 1_0e6") == {
        "a": 1e6, "b": -2.5e-3, "c": 5.0, "d": "1e6", "e": "1e", "f": "e5", "g": 12, "h": "1_0e6",  # not YAML 1.2
    }  # fmt: skip


def test_yaml_1_1_number_forms_are_not_numbers() -> None:
    """PyYAML's YAML 1.1 read 017 as octal 15, 1:20 as 80, 0x10 as 16, 0b11 as 3 and
    1_000 as 1000 (a t_end of 0400 ran 256 s); as YAML 1.2 reads them, 017 is 17 and the
    others are text, which a number refuses."""
    from pipeline.study.config import load_yaml

    assert load_yaml("a: 017\nb: 1:20\nc: 0x10\nd: 0b11\ne: 1_000\nf: 0o17\ng: -0\nh: +3\ni: 5.\nj: .inf") == {
        "a": 17, "b": "1:20", "c": "0x10", "d": "0b11", "e": "1_000", "f": "0o17", "g": 0, "h": 3, "i": 5.0,
        "j": float("inf"),
    }  # fmt: skip
    with pytest.raises(ConfigError, match="solver.t_end: must be a number, not a string"):
        config_from_dict({"grid": {"lam": {"values": [1.0]}}, "solver": {"t_end": load_yaml("x: 1:20")["x"]}})


def test_a_number_too_long_to_read_is_one_line(tmp_path: Path) -> None:
    """5001 digits: Python refuses to convert them (4300); a traceback before."""
    path = tmp_path / "long.yaml"
    path.write_text("grid:\n  lam: {start: 0, stop: 1, num: 1" + "0" * 5000 + "}\n")
    with pytest.raises(ConfigError, match="a number it cannot read") as caught:
        load_config(path)
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize("key", ["study", "description"])
def test_a_name_yaml_reads_as_a_number_says_to_quote_it(key: str) -> None:
    with pytest.raises(ConfigError, match="YAML read it as a number: quote it"):
        config_from_dict({key: 1e3, "grid": {"lam": {"values": [1.0]}}})


@pytest.mark.parametrize("key", ["study", "description", "model", "parameters", "initial", "solver", "classifier",
                                 "run", "refine", "basins", "output"])  # fmt: skip
def test_a_null_top_level_key_is_refused(key: str) -> None:
    """``output:`` with nothing after it used to mean the default (results/<stem>.parquet
    relative to the working directory); every null top-level key is refused."""
    assert_message(error_for(base(**{key: None})), key, "is null (empty)", f"leave {key} out for its default")


def test_a_null_key_in_a_file_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "output_null.yaml"
    path.write_text("grid: {lam: {values: [1, 2]}}\noutput:\n")
    with pytest.raises(ConfigError, match=r"output_null.yaml: output: is null \(empty\); allowed: a non-empty path"):
        load_config(path)


def test_a_sweep_refuses_a_basins_section(tmp_path: Path) -> None:
    import pipeline
    from pipeline.study.config import check_no_basins

    data = base(basins={"samples": 2, "seed": 1, "box": {"q1_0": [-0.1, 0.1]}}, output=str(tmp_path / "b.parquet"))
    config = config_from_dict(data)  # pipeline basins reads it
    with pytest.raises(ConfigError, match=r"<dict>: basins: a basins: section belongs to `pipeline basins` configs"):
        check_no_basins(config)
    with pytest.raises(ConfigError, match="allowed: a sweep file without basins:"):
        pipeline.sweep(data, in_memory=True)
    check_no_basins(config_from_dict(base()))
    for name in ("basins_lambda.yaml", "basins_subcritical.yaml"):  # the shipped basins files still load
        assert load_config(ROOT / "configs" / name).basins is not None
    assert list(tmp_path.iterdir()) == []


def test_a_401_digit_number_is_out_of_the_float_range_not_infinite(tmp_path: Path) -> None:
    """10^400 is a whole number (finite) beyond the largest float, 1.798e308: the
    refusal says so, not "must be finite"."""
    path = tmp_path / "big.yaml"
    path.write_text("grid: {lam: {values: [1]}}\nsolver: {t_end: 1" + "0" * 400 + "}\n")
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    message = str(caught.value)
    assert "solver.t_end: is too large, beyond the float range (|x| <= 1.798e+308)" in message, message
    assert "finite, got" not in message and "\n" not in message
    assert_message(error_for(base(parameters={"kappa": -(10**400)})), "parameters.kappa", "beyond the float range")


@pytest.mark.parametrize("word", ["yes", "no", "on", "off", "Yes", "OFF"])
def test_yaml_1_1_booleans_are_text_and_a_flag_refuses_them(tmp_path: Path, word: str) -> None:
    """YAML 1.2 core schema: only true/false are booleans; ``certify: off`` used to be
    False silently. The word is text: a true-or-false key says what it takes."""
    from pipeline.study.config import dump_yaml, load_yaml

    assert load_yaml(f"a: {word}") == {"a": word}
    assert load_yaml(dump_yaml({"a": word})) == {"a": word} and f"'{word}'" in dump_yaml({"a": word})
    path = tmp_path / "flag.yaml"
    path.write_text(f"grid: {{lam: {{values: [1]}}}}\nsolver: {{certify: {word}}}\n")
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    assert f"solver.certify: must be true or false, got '{word}'; allowed: true or false" in str(caught.value)


def test_true_and_false_stay_booleans_and_the_shipped_configs_load() -> None:
    from pipeline.study.config import load_yaml

    assert load_yaml("a: true\nb: False\nc: TRUE\nd: 'true'") == {"a": True, "b": False, "c": True, "d": "true"}
    assert load_config(ROOT / "configs" / "lambda_mu.yaml").solver.certify is True
    for path in sorted((ROOT / "configs").glob("*.yaml")):  # no word of theirs changes meaning
        text = path.read_text()
        assert load_yaml(text) == yaml.safe_load(text), path
