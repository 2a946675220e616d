"""The chunk caches of finished sweeps (``python -m pipeline cache list|clean``).

A sweep keeps its finished chunks in ``<output dir>/.cache/<stem>-<key>/``, the key
a digest of the config's numbers, the engine and the numeric code
(``sweep.cache_directory``): a change of any of them starts a new directory and
leaves the old one behind. This module lists those directories (size, age, which
current config each belongs to) and removes the stale ones: those that belong to no
current config (the sweep files given, by default ``configs/*.yaml``), no results
file and no config file named in its index owns (``OWNERS``), optionally only those
older than some days. A directory a live sweep holds is never removed:
when it carries a lock file (LOCK_NAMES), the lock is taken without waiting
(``filelock``) and the directory is skipped if that fails.

A config that cannot be read as a sweep (or Herrmann-Jong) file is refused, never
skipped (``CacheError``, one line naming it): skipped, its cache would count as
stale and ``clean`` would remove it. So is a results folder that does not exist or
is not a folder (``check_folder``).
"""

from __future__ import annotations

import os
import re
import shutil
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import yaml

#: The cache folder's name beside the results (``sweep.CACHE_FOLDER``).
CACHE_FOLDER = ".cache"
#: Lock files a running sweep may hold, relative to a cache directory: inside it, or
#: a sibling named after it.
LOCK_NAMES: tuple[str, ...] = (".lock", "../{name}.lock")
#: Seconds per day (for ``older_than`` in days).
DAY = 86_400.0


class CacheError(ValueError):
    """A config or folder ``cache list|clean`` cannot use; ``str()`` is one line
    naming the file, what is wrong and what is allowed."""


def check_folder(folder: str | os.PathLike) -> Path:
    """``folder`` as given, if it is an existing folder (a results folder or its
    .cache); raises CacheError (one line) otherwise."""
    path = Path(folder)
    allowed = "allowed: a results folder (holding .cache/) or its .cache folder"
    if not path.exists():
        raise CacheError(f"{folder}: no such folder; {allowed}")
    if not path.is_dir():
        raise CacheError(f"{folder}: not a folder; {allowed}")
    return path


@dataclass(frozen=True)
class CacheEntry:
    """One cache directory: its ``path``, total ``size`` (bytes), ``files``, the time
    of its newest file (``modified``, s since the epoch) and what it belongs to
    (``owners``, see OWNERS: the paths of the current configs, of the results files
    that name it and of the config file its index names; empty: stale)."""

    path: Path
    size: int
    files: int
    modified: float
    owners: tuple[str, ...]

    @property
    def stale(self) -> bool:
        return not self.owners

    def age_days(self, now: float | None = None) -> float:
        return ((time.time() if now is None else now) - self.modified) / DAY


def cache_root(folder: str | os.PathLike) -> Path:
    """The cache folder of a results folder (``results`` -> ``results/.cache``); a
    path that already is a cache folder stays as it is."""
    folder = Path(folder)
    return folder if folder.name == CACHE_FOLDER else folder / CACHE_FOLDER


def _usage(directory: Path) -> tuple[int, int, float]:
    size = files = 0
    newest = directory.stat().st_mtime
    for path in directory.rglob("*"):
        try:
            info = path.stat()
        except OSError:  # removed meanwhile
            continue
        if path.is_file():
            size, files = size + info.st_size, files + 1
        newest = max(newest, info.st_mtime)
    return size, files, newest


def _is_pfluger_file(path: Path) -> bool:
    """Whether ``path`` is a valid ``pipeline pfluger figures`` file: one of its
    sections there (an empty file is no such file: its defaults would load)."""
    from pipeline.study.config import ConfigError, load_yaml
    from pipeline.study.pfluger_config import KEYS, load_settings

    try:
        load_settings(path)  # bounded and checked first
        raw = load_yaml(path.read_text(encoding="utf-8"))
    except (ConfigError, OSError, ValueError, yaml.YAMLError):
        return False
    return isinstance(raw, dict) and any(section in raw for section in KEYS)


def current_caches(config_paths: Iterable[str | os.PathLike]) -> dict[Path, list[str]]:
    """The cache directory of each sweep file (resolved) -> the files it belongs to
    (relative outputs taken from the working directory and from the file's project).
    A Herrmann-Jong file (two sweeps) counts with both. A file that is neither
    (missing, unreadable, invalid) raises CacheError naming it: its cache would
    otherwise count as stale."""
    from pipeline.study.config import ConfigError, load_config
    from pipeline.study.sweep import cache_directory

    owners: dict[Path, list[str]] = {}
    for path in config_paths:
        try:
            configs = [load_config(path)]
        except ConfigError as first:
            try:
                from pipeline.study.verify import load_verify_config

                configs = list(load_verify_config(Path(path))[:2])
            except (ConfigError, OSError, ValueError):
                configs = None
            if configs is None and _is_pfluger_file(Path(path)):
                configs = []  # the Pflüger figures are eigenvalue work: no chunk caches
            if configs is None:
                raise CacheError(
                    f"{first}; the caches of a config that cannot be read cannot be told apart from stale ones "
                    "(fix it, or name the current configs with --config)"
                ) from None
        # A relative output is relative to where the sweep ran: the working directory,
        # or the project the file is in (the folder above configs/): both are kept.
        project = Path(path).resolve().parent.parent
        for config in configs:
            located = [config]
            if not config.output.is_absolute():
                located.append(replace(config, output=project / config.output))
            places = {found.resolve() for placed in located for found in _directories(placed, cache_directory)}
            for place in places:
                owners.setdefault(place, []).append(str(path))
    return owners


def results_caches(folder: str | os.PathLike) -> dict[Path, list[str]]:
    """The chunk cache each results file beside the cache folder of ``folder`` would
    use now (resolved; the one ``pipeline info FILE`` names: its stored config with
    the file as output) -> those files. Only the file's metadata is read (a basins
    table: the table, which is small); a file that is no results table is skipped:
    it names no cache."""
    from pipeline.study.config import config_from_dict
    from pipeline.study.store import is_basins_table, read_metadata
    from pipeline.study.sweep import cache_directory

    owners: dict[Path, list[str]] = {}
    root = cache_root(folder)
    # Beside the cache folder as given and, where it is a link, beside the folder it
    # points to: the results there name these caches too (a clean through a linked
    # .cache removed caches their results files named).
    folders = dict.fromkeys([root.parent, root.resolve().parent])
    try:
        files = sorted(path for place in folders for path in place.glob("*.parquet") if path.is_file())
    except OSError:
        return owners
    for path in files:
        try:
            metadata = read_metadata(path)
            if is_basins_table(metadata):
                from pipeline.study.basins import basins_cache_directory
                from pipeline.study.basins_file import read_basins_table

                table = read_basins_table(path)
                places = [basins_cache_directory(replace(table.config, output=path), table.basins)]
            else:
                config = config_from_dict(metadata["config"], source=str(path))
                places = [cache_directory(replace(config, output=path))]
        except (ValueError, OSError, KeyError, TypeError, ImportError, AttributeError):
            continue  # ResultsError and ConfigError are ValueErrors: not a results file of ours
        for place in places:
            owners.setdefault(place.resolve(), []).append(str(path))
    return owners


#: The key of a cache index's header (``reuse.INDEX_NAME``) that names the sweep
#: file the sweep ran from, when the sweep recorded it, and the key of that file's
#: SHA-256 then (``file_hash``): the file owns the cache while it still hashes so.
INDEX_CONFIG_KEY = "config"
INDEX_CONFIG_HASH_KEY = "config_sha256"


def file_hash(path: Path) -> str | None:
    """SHA-256 (hex) of the bytes of the file at ``path``, None if it cannot be read."""
    import hashlib

    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None


def index_config(directory: Path) -> Path | None:
    """The sweep file the index of the cache ``directory`` names (INDEX_CONFIG_KEY),
    if it names one, it exists (anywhere: my/chain3.yaml as well as configs/) and its
    bytes are as when the sweep ran (INDEX_CONFIG_HASH_KEY; an index without the hash
    keeps it): edited, its new sweep has a new cache and the old one is stale, else an
    edited file would own every cache it ever made. By the file's bytes, not by loading
    it: the answer does not depend on the working directory, on --set overrides of that
    sweep, or on whether the file still loads. None otherwise (no index, a damaged one,
    no such key, the file gone or changed)."""
    from pipeline.study.chunks import ChunkError, read_bytes, split
    from pipeline.study.reuse import INDEX_NAME

    try:
        header, _ = split(read_bytes(directory / INDEX_NAME))
    except (ChunkError, OSError):
        return None
    named = header.get(INDEX_CONFIG_KEY)
    if not isinstance(named, str) or not named:
        return None
    path = Path(named)
    try:
        if not path.is_file():
            return None
    except OSError:
        return None
    recorded = header.get(INDEX_CONFIG_HASH_KEY)
    return path if not isinstance(recorded, str) or file_hash(path) == recorded else None


#: What can own a cache directory, in the order ``CacheEntry.owners`` lists them:
#: a current config (given, or configs/*.yaml), a results file beside the cache
#: folder that names it (``results_caches``), the config file its index names
#: (``index_config``) while that file is unchanged since. A cache none owns is stale.
OWNERS = ("config", "results file", "indexed config")


def _directories(config, cache_directory) -> list[Path]:
    """The chunk caches a config uses: the sweep's, and a basins study's own
    (``basins.basins_cache_directory``) when it has a ``basins`` section."""
    found = [cache_directory(config)]
    if getattr(config, "basins", None) is not None:
        try:
            from pipeline.study.basins import basins_cache_directory
        except ImportError:  # a basins module without a chunk cache
            return found
        found.append(basins_cache_directory(config, config.basins))
    return found


def list_caches(folder: str | os.PathLike, config_paths: Iterable[str | os.PathLike] = ()) -> list[CacheEntry]:
    """Every cache directory under ``cache_root(folder)``, oldest first."""
    root = cache_root(folder)
    if not root.is_dir():
        return []
    owners = current_caches(config_paths)
    results = results_caches(folder)
    entries = []
    for directory in sorted(p for p in root.iterdir() if is_chunk_cache(p)):
        size, files, modified = _usage(directory)
        place = directory.resolve()
        found = [*owners.get(place, ()), *results.get(place, ())]
        indexed = index_config(directory)
        if indexed is not None and not any(_same_file(indexed, owner) for owner in found):
            found.append(str(indexed))
        entries.append(CacheEntry(directory, size, files, modified, tuple(dict.fromkeys(found))))
    return sorted(entries, key=lambda entry: entry.modified)


def _same_file(path: Path, other: str) -> bool:
    try:
        return path.resolve() == Path(other).resolve()
    except OSError:
        return False


#: A chunk cache is named <output stem>-<20 hex digits> (sweep.cache_directory).
_CACHE_NAME = re.compile(r".+-[0-9a-f]{20}")


#: The temporaries a chunk write leaves when killed (store.write_atomic_bytes names
#: them ``.<name>.<random>.tmp``).
_CHUNK_TEMPORARY = re.compile(r"\..+\.chunk\.[A-Za-z0-9_]+\.tmp")


def _is_chunk_file(entry: Path) -> bool:
    """A chunk file: named so and starting with the chunk format's magic line."""
    from pipeline.study.chunks import CHUNK_SUFFIX, MAGIC

    if not entry.name.endswith(CHUNK_SUFFIX):
        return False
    with open(entry, "rb") as handle:
        return handle.read(len(MAGIC)) == MAGIC


def is_chunk_cache(path: Path) -> bool:
    """Whether ``path`` is a sweep's chunk cache: a real directory (not a link) named as
    sweep.cache_directory names them, holding nothing but chunk files (their magic
    line checked), its lock and chunk temporaries, and at least a chunk or the lock
    (an empty folder is nobody's we know). Anything else under a .cache folder (pip's,
    other tools', a user's) is never listed nor removed."""
    if path.is_symlink() or not path.is_dir() or not _CACHE_NAME.fullmatch(path.name):
        return False
    try:
        entries = list(path.iterdir())
        if not entries:
            return False
        return all(
            entry.is_file()
            and not entry.is_symlink()
            and (entry.name == ".lock" or _CHUNK_TEMPORARY.fullmatch(entry.name) or _is_chunk_file(entry))
            for entry in entries
        )
    except OSError:
        return False


def lock_files(directory: Path) -> list[Path]:
    """The lock files (LOCK_NAMES) that exist for a cache directory."""
    found = []
    for name in LOCK_NAMES:
        path = (directory / name.format(name=directory.name)).resolve()
        if path.is_file():
            found.append(path)
    return found


def remove_unless_locked(directory: Path) -> bool:
    """Remove ``directory`` unless a live sweep holds one of its lock files; True if
    removed. Each existing lock is acquired without waiting and held during removal
    (without the filelock package a directory with a lock file is kept)."""
    locks = lock_files(directory)
    if locks:
        try:
            from filelock import FileLock, Timeout
        except ImportError:  # cannot tell whether the lock is held: keep the directory
            return False
    held = []
    try:
        for path in locks:
            lock = FileLock(str(path))
            try:
                lock.acquire(timeout=0)
            except Timeout:
                return False
            held.append(lock)
        shutil.rmtree(directory)
        return True
    finally:
        for lock in held:
            lock.release()


@dataclass(frozen=True)
class CleanResult:
    """What ``clean`` did (or, with ``dry_run``, would do)."""

    removed: tuple[CacheEntry, ...]
    kept: tuple[CacheEntry, ...]
    locked: tuple[CacheEntry, ...]

    @property
    def freed(self) -> int:
        return sum(entry.size for entry in self.removed)


def clean(
    folder: str | os.PathLike,
    config_paths: Sequence[str | os.PathLike] = (),
    *,
    older_than: float | None = None,
    dry_run: bool = False,
    now: float | None = None,
) -> CleanResult:
    """Remove the stale cache directories (owned by no current config in
    ``config_paths``, no results file and no indexed config: ``list_caches``) under
    ``folder``, only those older than ``older_than`` days if given; never one a live
    sweep holds, an existing results file or an existing config file points to.
    ``dry_run``: remove nothing, report what would go."""
    removed, kept, locked = [], [], []
    for entry in list_caches(folder, config_paths):
        if not entry.stale or (older_than is not None and entry.age_days(now) < older_than):
            kept.append(entry)
        elif dry_run:
            removed.append(entry)
        elif remove_unless_locked(entry.path):
            removed.append(entry)
        else:
            locked.append(entry)
    return CleanResult(tuple(removed), tuple(kept), tuple(locked))


def human_size(size: float) -> str:
    """Bytes as B, kB, MB or GB (powers of 1000)."""
    for unit in ("B", "kB", "MB", "GB"):
        if size < 1000 or unit == "GB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1000
    return f"{size:.1f} GB"


def human_age(days: float) -> str:
    """An age in days as minutes, hours or days."""
    if days < 1 / 24:
        return f"{days * 1440:.0f} min"
    if days < 1:
        return f"{days * 24:.1f} h"
    return f"{days:.1f} d"


def kept_chunks(config) -> tuple[int, int | None]:
    """How many chunks of the sweep of ``config`` (a SweepConfig) its chunk cache
    holds now, and of how many (None for a refined grid: its chunks are known only as
    it runs): what an interrupted sweep keeps, and a rerun resumes from. A chunk
    counts if its file is there under its name (a rerun checks it before use)."""
    from pipeline.study.chunks import CHUNK_SUFFIX
    from pipeline.study.grid import grid_chunks
    from pipeline.study.reuse import INDEX_NAME
    from pipeline.study.sweep import cache_directory

    directory = cache_directory(config)
    try:
        present = {path.name for path in directory.glob(f"*{CHUNK_SUFFIX}") if path.is_file()} - {INDEX_NAME}
    except OSError:
        present = set()
    if config.refine.levels > 0:
        return len(present), None
    chunks = grid_chunks(config.n_points, config.run.chunk_size)
    return sum(f"{chunk.name}{CHUNK_SUFFIX}" in present for chunk in chunks), len(chunks)
