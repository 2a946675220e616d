"""pipeline.engines.registry: engine names resolve without importing the compiled
engine, and a numba that is installed but does not import is an error, never a
silent numpy run recorded under the name numba."""

from __future__ import annotations

import builtins

import pytest

from pipeline.engines import registry


def test_numpy_and_unknown_names():
    assert registry.get_engine("numpy") is registry.numpy_engine
    assert registry.resolve_engine("numpy") == "numpy"
    with pytest.raises(ValueError, match="allowed"):
        registry.get_engine("cuda")


def test_auto_follows_whether_numba_is_installed(monkeypatch):
    monkeypatch.setattr(registry, "numba_installed", lambda: False)
    assert registry.resolve_engine("auto") == "numpy"
    assert registry.get_engine("auto") is registry.numpy_engine
    with pytest.raises(RuntimeError, match="needs the numba package"):
        registry.get_engine("numba")


def test_installed_but_broken_numba_is_an_error(monkeypatch):
    """resolve_engine says numba (it goes into the cache key and the results'
    provenance), so get_engine must not fall back to numpy behind its back."""
    monkeypatch.setattr(registry, "numba_installed", lambda: True)
    real_import = builtins.__import__

    def broken(name, globals=None, locals=None, fromlist=(), level=0):
        if "numba_engine" in name or "numba_engine" in (fromlist or ()):
            raise ImportError("numba needs numpy < 2.5 (simulated)")
        return real_import(name, globals, locals, fromlist, level)

    monkeypatch.setattr(builtins, "__import__", broken)
    assert registry.resolve_engine("auto") == "numba"
    for name in ("auto", "numba"):
        with pytest.raises(registry.EngineUnavailable, match=r"numba is installed but does not import .*engine: numpy"):
            registry.get_engine(name)


@pytest.mark.slow  # two sweeps in fresh processes: ~8 s
def test_a_broken_numba_is_one_line_and_numpy_still_runs(tmp_path, smoke_dict):
    """A numba package that raises on import (earlier on the path): engine numpy runs
    (nothing asks for numba), engine auto and numba say so in one line, exit 2."""
    import os
    import subprocess
    import sys

    import yaml

    fake = tmp_path / "fake" / "numba"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('simulated broken numba')\n")
    package = os.path.dirname(os.path.dirname(registry.__file__))
    env = os.environ | {"PYTHONPATH": os.pathsep.join([str(tmp_path / "fake"), os.path.dirname(package)])}
    results = {}
    for engine in ("numpy", "auto"):
        config = tmp_path / f"{engine}.yaml"
        config.write_text(yaml.safe_dump({**smoke_dict, "output": str(tmp_path / f"{engine}.parquet"),
                                          "solver": {"t_end": 50, "engine": engine}}))  # fmt: skip
        results[engine] = subprocess.run(
            [sys.executable, "-m", "pipeline", "sweep", str(config), "--quiet"],
            capture_output=True, text=True, env=env, cwd=tmp_path,
        )  # fmt: skip
    assert results["numpy"].returncode == 0, results["numpy"].stderr
    broken = results["auto"]
    assert broken.returncode == 2 and "Traceback" not in broken.stderr
    assert broken.stderr.strip().count("\n") == 0 and "numba is installed but does not import" in broken.stderr
