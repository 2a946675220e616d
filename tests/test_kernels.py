"""pipeline.study.kernels: the kernels a sweep needs are compiled before it, the
second in a child process beside the first (a failed child costs only its time)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from pipeline.engines.registry import resolve_engine
from pipeline.study import kernels
from pipeline.study.config import config_from_dict

needs_numba = pytest.mark.skipif(resolve_engine("auto") != "numba", reason="numba is not installed")


def _config(smoke_dict, **solver):
    return config_from_dict({**smoke_dict, "solver": {"t_end": 200, "engine": "numba", **solver}})


def test_a_failed_child_leaves_the_kernel_to_this_process(smoke_dict, monkeypatch):
    """The child compiling the flow dies at once: the flow is compiled here after the
    integrator, each once, in that order."""
    import pipeline.engines.numba_engine as numba_engine
    import pipeline.engines.numba_flow as numba_flow

    loaded: list[str] = []
    monkeypatch.setattr(numba_engine, "warm_up", lambda models: loaded.append("kernel"))
    monkeypatch.setattr(numba_flow, "warm_up", lambda models: loaded.append("flow"))
    started: list[tuple[str, ...]] = []

    def failing(model, kinds):
        started.append(kinds)
        return [subprocess.Popen([sys.executable, "-c", "raise SystemExit(3)"])]

    monkeypatch.setattr(kernels, "_start_children", failing)
    kernels.compile_side_by_side(_config(smoke_dict), ("kernel", "flow"))
    assert started == [("flow",)] and loaded == ["kernel", "flow"]
    loaded.clear()
    started.clear()
    kernels.compile_side_by_side(_config(smoke_dict), ("flow",))  # one kernel: no child
    assert started == [] and loaded == ["flow"]


def test_no_children_without_a_second_core_or_a_sendable_model(monkeypatch):
    from pipeline.models import get_model

    monkeypatch.setattr(kernels, "_usable_cores", lambda: 1)
    assert kernels._start_children(get_model("ziegler", "cubic"), ("flow",)) == []
    monkeypatch.setattr(kernels, "_usable_cores", lambda: 2)
    assert kernels._start_children(lambda: None, ("flow",)) == []  # a lambda cannot be pickled


@needs_numba
@pytest.mark.slow
def test_the_child_compiles_what_this_process_then_loads(smoke_dict, tmp_path, monkeypatch):
    """In fresh caches, the flow compiled by the child is loaded here from numba's disk
    cache (a hit, no compilation here), the integrator compiled here."""
    script = f"""
import sys
from pipeline.study import kernels
from pipeline.study.config import config_from_dict
from pipeline.engines import numba_engine, numba_flow
config = config_from_dict({{**{smoke_dict!r}, "solver": {{"t_end": 200, "engine": "numba"}}}})
kernels.compile_side_by_side(config, ("kernel", "flow"))
model = config.model.resolve()
flow = numba_flow.flow_module(model)._flow.stats
kernel = numba_engine.kernel_module(model)._integrate.stats
print(sum(flow.cache_hits.values()), sum(flow.cache_misses.values()), sum(kernel.cache_misses.values()))
"""
    env = {"PIPELINE_CACHE_DIR": str(tmp_path / "pipeline"), "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=os.environ | env, cwd=tmp_path, check=True
    )
    flow_hits, flow_misses, kernel_misses = map(int, done.stdout.split())
    assert (flow_hits, flow_misses, kernel_misses) == (1, 0, 1)


@needs_numba
@pytest.mark.slow
def test_a_model_of_ones_own_on_a_path_added_at_run_time_compiles_in_the_child(tmp_path):
    """The child is given this process's import path: a user's model module found only
    on a path the caller added at run time (not the working directory, not PYTHONPATH)
    is compiled by the child and loaded here from numba's disk cache."""
    import shutil
    from pathlib import Path

    models = tmp_path / "models"
    models.mkdir()
    shutil.copy(Path(__file__).parent / "models_example" / "pendulum.py", models / "my_pendulum_child.py")
    script = f"""
import sys
sys.path.insert(0, {str(models)!r})
from pipeline.study import kernels
from pipeline.study.config import config_from_dict
from pipeline.engines import numba_flow
config = config_from_dict({{
    "model": {{"name": "pendulum", "variant": "exact", "module": "my_pendulum_child"}},
    "grid": {{"lam": {{"values": [0.5, 1.0]}}}},
    "solver": {{"t_end": 200, "engine": "numba"}},
    "output": {str(tmp_path / "p.parquet")!r},
}})
kernels.compile_side_by_side(config, ("kernel", "flow"))
flow = numba_flow.flow_module(config.model.resolve())._flow.stats
print(sum(flow.cache_hits.values()), sum(flow.cache_misses.values()))
"""
    env = {"PIPELINE_CACHE_DIR": str(tmp_path / "pipeline"), "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=os.environ | env, cwd=tmp_path, check=True
    )
    assert tuple(map(int, done.stdout.split())) == (1, 0)


def test_a_fully_cached_sweep_asks_nothing_of_the_engines(smoke_dict, monkeypatch):
    """Every chunk cached: compile_kernels returns before it resolves the engine or
    asks numba's cache (either would import numba and the generated-code modules)."""

    def refuse(config):
        raise AssertionError("the engines were asked")

    monkeypatch.setattr(kernels, "has_pending_chunks", lambda config, force=False: False)
    monkeypatch.setattr(kernels, "needed_kernels", refuse)
    monkeypatch.setattr(kernels, "missing_kernels", refuse)
    assert kernels.compile_kernels(_config(smoke_dict)) is False


#: What a fully cached rerun must not import: the symbolic and compiler stacks.
HEAVY_MODULES = ("sympy", "numba", "pipeline.models.codegen", "pipeline.engines.numba_engine")


@needs_numba
@pytest.mark.slow
def test_a_cached_rerun_imports_neither_sympy_nor_numba(smoke_dict, tmp_path):
    """A rerun of a sweep whose every chunk is cached (engine auto) loads no kernel:
    nothing it runs needs sympy or numba (they cost ~0.7 s of a ~1.5 s rerun)."""
    import yaml

    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump({**smoke_dict, "solver": {"t_end": 200, "engine": "auto"}}))
    env = os.environ | {"PYTHONPATH": str(kernels.Path(kernels.pipeline.__file__).resolve().parents[1])}
    probe = (
        "import sys, runpy; sys.argv = ['pipeline', 'sweep', sys.argv[1], '--quiet']\n"
        "try:\n    runpy.run_module('pipeline', run_name='__main__')\nexcept SystemExit:\n    pass\n"
        f"print(sorted(m for m in {HEAVY_MODULES!r} if m in sys.modules))"
    )
    command = [sys.executable, "-c", probe, str(path)]
    first = subprocess.run(command, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    again = subprocess.run(command, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert "nothing computed" in again.stdout and again.stdout.strip().splitlines()[-1] == "[]", again.stdout
