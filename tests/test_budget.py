"""Tests of pipeline.study.budget: no run is unbounded (issue 15, part 2).

References: the two-bar column's linear matrices written out by hand from model.md
(M0, C, S below; numpy's eig of their first-order form, independent of the generated
code), the RK4 amplification polynomial R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 (its
real root of R(x) = 1 and |R(iy)|^2 = 1 - y^6/72 + y^8/576), and the time-scale
invariance of the undamped model (every rate scales with sqrt(c))."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from pipeline.analysis.timestep import STABILITY_LIMIT, auto_step
from pipeline.models import get_model
from pipeline.study import budget
from pipeline.study.budget import check_step_budget, sample_indices, step_need
from pipeline.study.config import ConfigError, config_from_dict, load_config

ROOT = Path(__file__).resolve().parents[1]
SOURCE = "budget.yaml"


def two_bar_jacobian(lam=1.0, mu=0.1, c=1.0, kappa=1.0, beta=1.0, gamma=0.0) -> np.ndarray:
    """The first-order Jacobian at q = 0 from model.md's T, V, R, Q by hand."""
    mass = np.array([[3.0, 1.0], [1.0, 1.0]])
    damping = mu * np.array([[1.0 + beta, -beta], [-beta, beta]])
    stiffness = c * np.array([[1.0 + kappa, -kappa], [-kappa, kappa]]) - gamma * np.diag([3.0, 1.0])
    stiffness = stiffness - lam * c * np.array([[1.0, -1.0], [0.0, 0.0]])  # the follower force's work
    jac = np.zeros((4, 4))
    jac[:2, 2:] = np.eye(2)
    jac[2:, :2] = -np.linalg.solve(mass, stiffness)
    jac[2:, 2:] = -np.linalg.solve(mass, damping)
    return jac


def config(**sections: object):
    data = {"grid": {"lam": {"values": [1.0]}}}
    data.update(sections)
    return config_from_dict(data, source=SOURCE)


def refusal(cfg) -> str:
    with pytest.raises(ConfigError) as info:
        check_step_budget(cfg)
    message = str(info.value)
    assert len(message.splitlines()) == 1 and message.startswith(f"{SOURCE}: ") and "; allowed: " in message
    return message


def shipped_configs():
    for path in sorted((ROOT / "configs").glob("*.yaml")):
        raw = yaml.safe_load(path.read_text())
        if "grid" in raw:
            yield path.name, load_config(path)
        else:  # a file of several studies (herrmann_jong.yaml)
            for name, section in raw.items():
                if isinstance(section, dict) and "grid" in section:
                    yield f"{path.name}:{name}", config_from_dict(section, source=str(path))


@pytest.mark.parametrize(("name", "cfg"), list(shipped_configs()), ids=lambda v: v if isinstance(v, str) else "")
def test_every_shipped_study_is_within_the_budget(name: str, cfg) -> None:
    need = step_need(cfg)
    assert need.problem is None and 0 < need.steps <= cfg.solver.max_steps, (name, need)
    assert need.checked == need.total  # small grids: every parameter point


def test_a_stiff_point_is_refused_naming_it_and_why() -> None:
    """mu = 1e6: the fastest decay from the hand-written matrices sets dt auto by
    RK4 stability, dt = STABILITY_LIMIT / |s|, so the steps are t_max |s| / STABILITY_LIMIT."""
    fastest = np.abs(np.linalg.eigvals(two_bar_jacobian(mu=1e6))).max()
    cfg = config(parameters={"mu": 1e6})
    need = step_need(cfg)
    assert abs(need.fastest) == pytest.approx(fastest, rel=1e-6)
    assert need.steps == pytest.approx(cfg.solver.t_max * fastest / STABILITY_LIMIT, rel=1e-6)
    message = refusal(cfg)
    assert "solver.max_steps: lam = 1, mu = 1e+06: the fastest decay |s| = 3.35e+06 1/s" in message
    assert f"{need.steps:.3g} steps up to t_max 1600 s > solver.max_steps 2,000,000" in message


@pytest.mark.parametrize(
    ("sections", "named"),
    [
        ({"parameters": {"c": 1e6}}, "c = 1e+06: the fastest oscillation"),
        ({"parameters": {"beta": 1e6, "kappa": 1e-12}}, "kappa = 1e-12, beta = 1e+06: the fastest decay"),
        ({"solver": {"t_end": 1e9}}, "lam = 1: the fastest oscillation"),
        ({"grid": {"lam": {"values": [1.0, -1e6]}}}, "lam = -1e+06"),
        ({"model": {"name": "chain", "n_links": 3}, "parameters": {"eta": 1e6}}, "eta = 1e+06"),
    ],
)
def test_the_attack_configs_are_refused(sections: dict, named: str) -> None:
    assert named in refusal(config(**sections))


def test_the_refusal_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "stiff.yaml"
    path.write_text("grid: {mu: {values: [0.1, 1.0e+6]}}\n")
    with pytest.raises(ConfigError) as info:
        check_step_budget(load_config(path))
    assert str(info.value).startswith(f"{path}: solver.max_steps: mu = 1e+06")


def test_a_larger_budget_admits_the_stiff_point() -> None:
    need = step_need(config(parameters={"mu": 1e3}))
    assert need.problem is not None
    check_step_budget(config(parameters={"mu": 1e3}, solver={"max_steps": math.ceil(need.steps)}))


def test_time_scale_invariance_of_the_step_count() -> None:
    """Undamped, every rate scales with sqrt(c): c = 1e6 needs 1000 times the steps."""
    one = step_need(config(parameters={"mu": 0.0}))
    fast = step_need(config(parameters={"mu": 0.0, "c": 1e6}))
    assert fast.steps == pytest.approx(1000.0 * one.steps, rel=1e-9)


def _growth_error(dt: float, omega: float) -> float:
    """RK4's error (1/s) in the growth rate of an undamped mode i omega."""
    y = omega * dt
    return -0.5 * math.log(1.0 - y**6 / 72.0 + y**8 / 576.0) / dt


def test_an_explicit_step_must_resolve_the_growth_rate() -> None:
    """Undamped at lam = 0 the squared frequencies are (7 +- sqrt 41) / 4; the step
    whose RK4 growth-rate error reaches growth_tol sqrt(c) = 1e-3 1/s is the limit."""
    omega = math.sqrt((7.0 + math.sqrt(41.0)) / 4.0)
    limit = brentq(lambda dt: _growth_error(dt, omega) - 1e-3, 0.01, 1.0)
    sections = {"grid": {"lam": {"values": [0.0]}}, "parameters": {"mu": 0.0}}
    check_step_budget(config(**sections, solver={"dt": 0.99 * limit}))
    message = refusal(config(**sections, solver={"dt": 1.01 * limit}))
    assert "solver.dt: " in message and "RK4's error in the growth rate" in message and "lam = 0" in message


def test_an_explicit_step_must_be_stable_on_the_fastest_decay() -> None:
    """mu = 1e3: the fast real eigenvalue x dt must stay inside R(x) <= 1, x >= x*."""
    roots = np.roots([1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0])  # R(x) = 1 <=> x (1 + x/2 + x^2/6 + x^3/24) = 0
    edge = float(roots[np.abs(roots.imag) < 1e-12].real[0])
    fast = np.linalg.eigvals(two_bar_jacobian(mu=1e3))
    s = fast[np.argmax(np.abs(fast))]
    assert abs(s.imag) < 1e-9 * abs(s) and edge == pytest.approx(-2.7852935634, rel=1e-9)
    solver = {"t_end": 100}
    check_step_budget(config(parameters={"mu": 1e3}, solver={**solver, "dt": 0.999 * edge / s.real}))
    message = refusal(config(parameters={"mu": 1e3}, solver={**solver, "dt": 1.001 * edge / s.real}))
    assert "solver.dt: " in message and "beyond RK4's stability bound" in message and "mu = 1000" in message


def test_the_paper_case_with_a_200_s_step_is_refused() -> None:
    with pytest.raises(ConfigError, match="solver.dt: "):
        config(solver={"t_end": 200, "dt": 1e6})
    assert "solver.dt" in refusal(config(solver={"t_end": 200, "dt": 1.0}))


def test_a_big_grid_is_checked_at_its_corners_and_a_sample(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(budget, "EXHAUSTIVE_WORK", 50)
    monkeypatch.setattr(budget, "SAMPLE_WORK", 20)
    grid = {"lam": {"start": 0.0, "stop": 5.0, "num": 30}, "mu": {"start": 1e6, "stop": 0.0, "num": 30}}
    need = step_need(config(grid=grid))
    assert need.checked < need.total == 900 and need.point["mu"] == 1e6 and need.problem is not None
    fine = step_need(config(grid={**grid, "mu": {"start": 0.0, "stop": 1.0, "num": 30}}))
    assert fine.problem is None and fine.checked < fine.total


def test_chunking_does_not_change_the_outcome(monkeypatch: pytest.MonkeyPatch) -> None:
    grid = {"lam": {"start": 0.0, "stop": 5.0, "num": 17}, "mu": {"start": 0.0, "stop": 3.0, "num": 13}}
    whole = step_need(config(grid=grid))
    monkeypatch.setattr(budget, "CHUNK_WORK", 7)
    assert step_need(config(grid=grid)) == whole


@settings(max_examples=60, deadline=None)
@given(shape=st.lists(st.integers(1, 40), min_size=0, max_size=12), size=st.integers(1, 500))
def test_a_sample_holds_every_corner(shape: list[int], size: int) -> None:
    values = [np.random.default_rng(n).permutation(n).astype(float) for n in shape]
    picked = sample_indices(tuple(shape), values, size)
    total = math.prod(shape)
    if total <= size:
        assert picked is None
        return
    assert np.all(np.diff(picked) > 0) and picked[0] >= 0 and picked[-1] < total
    low = [int(np.argmin(v)) for v in values]
    high = [int(np.argmax(v)) for v in values]
    assert np.ravel_multi_index(low, shape) in picked and np.ravel_multi_index(high, shape) in picked
    if len(shape) <= budget.MAX_CORNER_AXES:
        corners = [[(high if (c >> i) & 1 else low)[i] for i in range(len(shape))] for c in range(2 ** len(shape))]
        assert set(np.ravel_multi_index(np.array(corners).T, shape).tolist()) <= set(picked.tolist())
    again = sample_indices(tuple(shape), values, size)
    assert np.array_equal(again, picked)  # deterministic


LOG_RATE = st.floats(-3.0, 6.0)


@settings(max_examples=40, deadline=None)
@given(lam=st.floats(-10.0, 10.0), log_mu=LOG_RATE, log_c=LOG_RATE, t_end=st.floats(10.0, 5000.0),
       max_steps=st.integers(10_000, 5_000_000))  # fmt: skip
def test_an_accepted_grid_needs_no_more_than_the_budget_at_any_point(lam, log_mu, log_c, t_end, max_steps) -> None:
    """Exhaustive on a small grid: the check accepts exactly when every point's
    t_max / dt auto (what the runs will use) is within solver.max_steps."""

    def axis(first: float, other: float) -> dict:  # an axis lists each value once
        return {"values": [first] if other == first else [first, other]}

    grid = {"lam": axis(0.0, lam), "mu": axis(0.0, 10.0**log_mu), "c": axis(1.0, 10.0**log_c)}
    cfg = config(grid=grid, solver={"t_end": t_end, "max_steps": max_steps})
    model = cfg.model.resolve()
    axes = {axis.name: axis.values for axis in cfg.axes}
    mesh = np.meshgrid(*axes.values(), indexing="ij")
    params = model.batch(**{name: m.ravel() for name, m in zip(axes, mesh, strict=True)})
    steps = cfg.solver.t_max / auto_step(model, params, cfg.classifier.growth_tol)
    need = step_need(cfg)  # screened by the norm bound: the decision exact, the count bracketed
    assert need.steps <= steps.max() * (1 + 1e-12) and steps.max() <= max(need.steps, need.bound) * (1 + 1e-12)
    if steps.max() <= max_steps:
        check_step_budget(cfg)
    else:
        assert "solver.max_steps" in refusal(cfg)
        assert need.steps == pytest.approx(steps.max(), rel=1e-12)  # a refusal names the worst point
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(budget, "SCREEN", False)
        assert step_need(cfg).steps == pytest.approx(steps.max(), rel=1e-12)


@settings(max_examples=200, deadline=None)
@given(name=st.sampled_from(["lam", "mu", "c", "kappa", "beta", "gamma"]), log=st.floats(-6.0, 6.0),
       sign=st.sampled_from([1.0, -1.0]), model=st.sampled_from(["ziegler", "chain"]))  # fmt: skip
def test_the_norm_bound_never_undercounts(name: str, log: float, sign: float, model: str) -> None:
    """The screen's premise: t_max / dt auto <= _bound_steps at any admitted point."""
    chosen = get_model(model, "cubic", 4 if model == "chain" else None)
    value = sign * 10.0**log
    if not chosen.spec(name).admits(value):
        value = abs(value)
    params = chosen.batch(**{name: [value, chosen.spec(name).default]})
    exact = 1000.0 / auto_step(chosen, params, 1e-3)
    assert np.all(exact <= budget._bound_steps(chosen, params, 1e-3, 1000.0) * (1 + 1e-12))
