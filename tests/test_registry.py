"""pipeline.engines.registry: engine names resolve without importing the compiled
engine, and a numba that is installed but does not import is an error, never a
silent numpy run recorded under the name numba."""

from __future__ import annotations

import builtins
import importlib.util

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

    def broken(name, *args, **kwargs):
        if name == "pipeline.engines.numba_engine":
            raise ImportError("numba needs numpy < 2.5 (simulated)")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", broken)
    assert registry.resolve_engine("auto") == "numba"
    for name in ("auto", "numba"):
        with pytest.raises(RuntimeError, match=r"numba is installed but does not import .*solver.engine: numpy"):
            registry.get_engine(name)


def test_numba_installed_matches_find_spec():
    assert registry.numba_installed() is (importlib.util.find_spec("numba") is not None)
