"""The on-disk cache of generated model code.

Generated modules are plain Python files named by a digest of everything they are
made from (the model's statement, the derivation and printing code, sympy's
version, the model's options), so a second run neither derives nor, with numba's
own cache beside them, compiles again. The directory is ``$PIPELINE_CACHE_DIR``, or
``$XDG_CACHE_HOME/pipeline/models`` (``~/.cache/pipeline/models``); when that cannot
be written, a directory in the system's temporary folder. Files are written under
a temporary name and renamed into place, so a reader never sees half a file.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
import threading
from collections.abc import Callable, Iterable
from functools import cache
from pathlib import Path
from types import ModuleType


def _writable(directory: Path) -> bool:
    try:
        directory.mkdir(parents=True, exist_ok=True)
        probe = directory / f".probe-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
        return True
    except OSError:
        return False


@cache
def cache_root() -> Path:
    """The directory of generated model code (created on first use)."""
    fallback = Path(tempfile.gettempdir()) / f"pipeline-{os.getuid() if hasattr(os, 'getuid') else 'user'}" / "models"
    explicit = os.environ.get("PIPELINE_CACHE_DIR")
    if explicit:
        chosen = Path(explicit).expanduser() / "models"
        if _writable(chosen):
            return chosen
        # One line, then on: a cache elsewhere costs nothing but the first compilation.
        sys.stderr.write(f"pipeline: PIPELINE_CACHE_DIR={explicit} is not writable; caching code in {fallback}\n")
        return fallback
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    preferred = base / "pipeline" / "models"
    if _writable(preferred):
        return preferred
    return fallback


def digest(parts: Iterable[str | bytes]) -> str:
    """A short SHA-256 digest of ``parts``."""
    h = hashlib.sha256()
    for part in parts:
        h.update(part if isinstance(part, bytes) else part.encode())
        h.update(b"\0")
    return h.hexdigest()[:16]


def _load(path: Path, module_name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(module_name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load generated module {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module  # numba's cache and pickling look modules up by name
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[module_name]
        raise
    return module


#: Serialises generating and loading modules across threads (re-entrant: a generated
#: module's source may need another model's code).
_LOADING = threading.RLock()
#: The generated modules this process has loaded completely (module name -> module).
_LOADED: dict[str, ModuleType] = {}

#: The last line of every generated file: the SHA-256 of everything before it.
_SEAL = "# sha256: "


def _sealed(text: str) -> str:
    body = text if text.endswith("\n") else text + "\n"
    return f"{body}{_SEAL}{hashlib.sha256(body.encode()).hexdigest()}\n"


def _intact(path: Path) -> bool:
    """Whether the file at ``path`` ends in a seal that matches its text (a truncated,
    edited or foreign file does not)."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError):
        return False
    body, _, seal = text.rstrip("\n").rpartition("\n")
    return seal.startswith(_SEAL) and seal[len(_SEAL) :] == hashlib.sha256((body + "\n").encode()).hexdigest()


def generated_module(stem: str, source: Callable[[], str]) -> ModuleType:
    """The module cached as ``stem``.py, made from ``source()`` when absent. Nothing on
    disk is trusted unchecked: a file whose seal (the SHA-256 of its text, its last
    line) does not match, or that does not load, is written again."""
    module_name = f"pipeline_generated_{stem}".replace("-", "_").replace(".", "_")
    loaded = _loaded(module_name)
    if loaded is not None:
        return loaded
    # One thread at a time: a second thread must not see the half-executed module
    # that _load has already put into sys.modules (the threads backend did), so the
    # fast path above trusts sys.modules only for a module in _LOADED, which is
    # filled once a module has run to its end.
    with _LOADING:
        loaded = _loaded(module_name)
        if loaded is None:
            loaded = _LOADED[module_name] = _generate_and_load(stem, module_name, source)
        return loaded


def _loaded(module_name: str) -> ModuleType | None:
    """The module of that name if this process loaded it completely and it is still
    the one in sys.modules (removing it there makes the next call load it again)."""
    module = _LOADED.get(module_name)
    return module if module is not None and sys.modules.get(module_name) is module else None


def _generate_and_load(stem: str, module_name: str, source: Callable[[], str]) -> ModuleType:
    root = cache_root()
    root.mkdir(parents=True, exist_ok=True)
    path = root / f"{stem}.py"
    if path.exists() and _intact(path):
        try:
            return _load(path, module_name)
        except Exception:  # sealed yet failing (e.g. a removed import): write it again
            pass
    text = _sealed(source())
    compile(text, str(path), "exec")  # a printing bug fails here, not half-way into a run
    handle, temporary = tempfile.mkstemp(dir=root, prefix=f".{stem}.", suffix=".tmp")
    with os.fdopen(handle, "w") as stream:
        stream.write(text)
    os.replace(temporary, path)
    return _load(path, module_name)
