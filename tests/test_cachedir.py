"""The chunk caches (pipeline.study.cachedir, `pipeline cache list|clean`): what is
current, what is stale, and that a cache a live sweep holds is never removed.

The caches here are made-up directories of sentinel files; nothing is simulated."""

from __future__ import annotations

import os
import time

import pytest
import yaml
from filelock import FileLock

from pipeline.cli import main
from pipeline.study import cachedir
from pipeline.study.chunks import MAGIC
from pipeline.study.config import load_config
from pipeline.study.sweep import cache_directory

DAY = 86_400


@pytest.fixture
def caches(tmp_path):
    """A results folder with four cache directories: the current one of a sweep file,
    a stale old one, a stale new one, and a stale old one a live sweep locks."""
    config_file = tmp_path / "configs" / "tiny.yaml"
    config_file.parent.mkdir()
    config_file.write_text(
        yaml.safe_dump(
            {
                "study": "tiny",
                "grid": {"lam": {"values": [1.0, 2.0]}},
                "output": str(tmp_path / "results" / "tiny.parquet"),
            }
        )  # fmt: skip
    )
    current = cache_directory(load_config(config_file))
    root = tmp_path / "results" / ".cache"
    names = ("tiny-00000000000000000a1d", "other-0000000000000000000e", "tiny-0000000000000000010c")
    old, new, locked = (root / name for name in names)
    for directory in (current, old, new, locked):
        directory.mkdir(parents=True)
        (directory / "chunk-0000000000-0000000002.chunk").write_bytes(MAGIC + b"x" * (1000 - len(MAGIC)))
    # Not chunk caches: another tool's folder, a link, a cache-named folder holding other files.
    (root / "pip").mkdir()
    (root / "pip" / "wheel").write_text("keep me")
    (root / "link-00000000000000000000").symlink_to(root / "pip")
    (root / "tiny-000000000000000000ff").mkdir()
    (root / "tiny-000000000000000000ff" / "notes.txt").write_text("keep me")
    (locked / ".lock").write_text("")
    past = time.time() - 10 * DAY
    for directory in (current, old, locked):
        for path in (*directory.iterdir(), directory):
            os.utime(path, (past, past))
    return {"config": config_file, "current": current, "old": old, "new": new, "locked": locked,
            "results": tmp_path / "results", "root": root}  # fmt: skip


def test_list_says_what_belongs_to_a_current_config(caches):
    entries = {entry.path: entry for entry in cachedir.list_caches(caches["results"], [caches["config"]])}
    assert set(entries) == {caches[k] for k in ("current", "old", "new", "locked")}
    assert entries[caches["current"]].owners == (str(caches["config"]),)
    assert all(entries[caches[k]].stale for k in ("old", "new", "locked"))
    assert entries[caches["old"]].size == 1000 and entries[caches["old"]].files == 1
    assert 9.9 < entries[caches["old"]].age_days() < 10.1 and entries[caches["new"]].age_days() < 0.1
    # The .cache folder itself may be given too.
    assert len(cachedir.list_caches(caches["results"] / ".cache")) == 4


def test_clean_removes_only_stale_unlocked_caches(caches, capsys):
    argv = ["cache", "clean", str(caches["results"]), "--config", str(caches["config"])]
    assert main([*argv, "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "would remove 3 stale caches" in out and all(caches[k].exists() for k in ("old", "new", "locked"))
    with FileLock(str(caches["locked"] / ".lock")):  # a sweep is running there
        assert main([*argv, "--older-than", "1"]) == 0
        out = capsys.readouterr().out
    assert not caches["old"].exists()
    assert caches["current"].exists() and caches["new"].exists()  # current; younger than a day
    assert caches["locked"].exists() and "running sweep holds it" in out
    assert main(argv) == 0  # the lock is free now, and no age limit
    assert not caches["locked"].exists() and not caches["new"].exists() and caches["current"].exists()
    assert "removed 2 stale caches" in capsys.readouterr().out


def test_list_command(caches, capsys):
    assert main(["cache", "list", str(caches["results"]), "--config", str(caches["config"])]) == 0
    out = capsys.readouterr().out
    lines = out.strip().splitlines()
    assert len(lines) == 5 and str(caches["config"]) in out
    assert "4 caches" in lines[-1] and "3 stale" in lines[-1]
    assert main(["cache", "list", str(caches["results"] / "nothing")]) == 2  # a folder given that is not there
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nothing: no such folder; allowed: a results folder" in err
    assert main(["cache", "list", "--config", str(caches["results"] / "missing.yaml")]) == 2


def test_sizes_and_ages_read_well():
    assert cachedir.human_size(999) == "999 B" and cachedir.human_size(108e6) == "108.0 MB"
    assert cachedir.human_age(0.5) == "12.0 h" and cachedir.human_age(3) == "3.0 d"


def test_clean_never_touches_what_is_not_a_chunk_cache(caches):
    cachedir.clean(caches["results"], [caches["config"]])
    root = caches["root"]
    assert (root / "pip" / "wheel").read_text() == "keep me"
    assert (root / "link-00000000000000000000").is_symlink()
    assert (root / "tiny-000000000000000000ff" / "notes.txt").read_text() == "keep me"
    listed = {entry.path.name for entry in cachedir.list_caches(caches["results"], [caches["config"]])}
    assert not listed & {"pip", "link-00000000000000000000", "tiny-000000000000000000ff"}


@pytest.mark.parametrize("content", ["grid: [1, 2\n", "grid:\n  lam: {values: [1.0]}\nsolver: {junk: 1}\n", ""])
def test_a_broken_config_is_refused_not_skipped(caches, capsys, content):
    """Skipped, a broken config's cache would count as stale and clean would remove
    it: one line naming the file, exit 2, nothing removed."""
    broken = caches["config"].parent / "broken.yaml"
    broken.write_text(content)
    for action in ("list", "clean"):
        argv = ["cache", action, str(caches["results"]), "--config", str(caches["config"]), "--config", str(broken)]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(broken) in err and "Traceback" not in err and "--config" in err
    assert all(caches[k].exists() for k in ("current", "old", "new", "locked"))
    with pytest.raises(cachedir.CacheError, match="broken.yaml"):
        cachedir.current_caches([broken])


def test_a_results_folder_that_is_a_file_or_missing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file").write_text("x")
    assert main(["cache", "clean", "file"]) == 2
    assert "file: not a folder" in capsys.readouterr().err and (tmp_path / "file").exists()
    # No folder given and no results/ here: nothing to list (the shipped configs all load).
    assert main(["cache", "list"]) == 0
    assert "results/.cache: no chunk caches (the folder does not exist)" in capsys.readouterr().out
    assert list(tmp_path.iterdir()) == [tmp_path / "file"]


def test_a_basins_studys_own_cache_belongs_to_its_config(tmp_path):
    from pipeline.study import basins

    config_file = tmp_path / "b.yaml"
    config_file.write_text(yaml.safe_dump({
        "study": "b", "grid": {"lam": {"values": [1.0, 2.0]}},
        "basins": {"samples": 2, "seed": 0, "box": {"q1_0": [-0.1, 0.1]}},
        "output": str(tmp_path / "results" / "b.parquet"),
    }))  # fmt: skip
    config = load_config(config_file)
    directory = basins.basins_cache_directory(config, config.basins)
    directory.mkdir(parents=True)
    (directory / "runs-000000000000-000000000002.chunk").write_bytes(MAGIC + b"x")
    (entry,) = cachedir.list_caches(tmp_path / "results", [config_file])
    assert entry.path == directory and entry.owners == (str(config_file),)


def test_a_pfluger_figures_file_owns_no_cache_and_breaks_nothing():
    """configs/pfluger.yaml is read by `pipeline pfluger figures`, not by a sweep: the
    cache commands' default set of configs includes it, and it owns no chunk caches."""
    from pipeline.study.verify import REPOSITORY

    assert cachedir.current_caches([REPOSITORY / "configs" / "pfluger.yaml"]) == {}


def test_a_sweep_of_another_commands_file_names_that_command(tmp_path):
    from pipeline.study.config import ConfigError
    from pipeline.study.verify import REPOSITORY

    with pytest.raises(ConfigError, match="pipeline pfluger figures"):
        load_config(REPOSITORY / "configs" / "pfluger.yaml")
    with pytest.raises(ConfigError, match="pipeline verify herrmann-jong"):
        load_config(REPOSITORY / "configs" / "herrmann_jong.yaml")


def test_folders_named_like_caches_but_not_ours_are_never_removed(caches):
    """A cache's name is not enough: its .chunk files must carry the chunk format's
    magic line, a .tmp file must be a chunk temporary, and an empty folder is kept."""
    root = caches["root"]
    photos = root / "photos-00000000000000000000"
    photos.mkdir()
    (photos / "holiday.tmp").write_text("precious")
    (root / "empty-11111111111111111111").mkdir()
    notes = root / "notes-44444444444444444444"
    notes.mkdir()
    (notes / "todo.chunk").write_text("my notes")
    assert not any(map(cachedir.is_chunk_cache, (photos, root / "empty-11111111111111111111", notes)))
    cachedir.clean(caches["results"], [caches["config"]])
    assert (photos / "holiday.tmp").read_text() == "precious" and (notes / "todo.chunk").read_text() == "my notes"
    assert (root / "empty-11111111111111111111").is_dir()
    assert cachedir.is_chunk_cache(caches["current"])  # a real cache still is one


def _results_file(path, config) -> None:
    """A file carrying the results metadata of ``config`` (what ``pipeline info`` and
    ``cache list`` read to name its chunk cache); no rows needed."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from pipeline.study.store import results_schema

    schema = results_schema(pa.schema([pa.field("point", pa.int64())]), config.to_dict())
    pq.write_table(pa.table({"point": pa.array([], pa.int64())}, schema=schema), path)


def test_a_cache_a_results_file_names_is_not_stale(tmp_path, capsys, monkeypatch):
    """A user's config outside configs/ (my/chain3.yaml): the results file beside the
    cache folder names its cache (as `pipeline info` does), so list and clean keep it."""
    mine = tmp_path / "my" / "chain3.yaml"
    mine.parent.mkdir()
    output = tmp_path / "results" / "chain3_tip.parquet"
    mine.write_text(yaml.safe_dump({"study": "mine", "grid": {"lam": {"values": [1.0, 2.0]}}, "output": str(output)}))
    config = load_config(mine)
    directory = cache_directory(config)
    directory.mkdir(parents=True)
    (directory / "chunk-0000000000-0000000002.chunk").write_bytes(MAGIC + b"x" * 100)
    _results_file(output, config)
    (tmp_path / "configs").mkdir()  # the default current configs (here: none) are not mine
    monkeypatch.chdir(tmp_path)
    (entry,) = cachedir.list_caches(tmp_path / "results", [])
    assert entry.owners == (str(output),) and not entry.stale
    assert main(["cache", "list", str(tmp_path / "results")]) == 0
    assert str(output) in capsys.readouterr().out
    assert main(["cache", "clean", str(tmp_path / "results")]) == 0
    assert "removed 0 stale caches" in capsys.readouterr().out and directory.exists()
    # Without the results file (and no config naming it) it is stale, and said so.
    output.unlink()
    (entry,) = cachedir.list_caches(tmp_path / "results", [])
    assert entry.stale
    assert main(["cache", "list", str(tmp_path / "results")]) == 0
    assert "stale (no current config, no results file here" in capsys.readouterr().out


def test_a_cache_whose_index_names_an_existing_config_is_not_stale(tmp_path, capsys, monkeypatch):
    """An interrupted sweep (no results file yet) of my/chain3.yaml: its index names
    the config file; while that file exists the cache is its, and clean keeps it."""
    import json

    from pipeline.study.reuse import INDEX_NAME

    mine = tmp_path / "my" / "chain3.yaml"
    mine.parent.mkdir()
    mine.write_text("study: mine\n")  # any existing file: the index names it
    directory = tmp_path / "results" / ".cache" / "chain3_tip-0123456789abcdef0123"
    directory.mkdir(parents=True)
    (directory / "chunk-0000000000-0000000002.chunk").write_bytes(MAGIC + b"x" * 100)
    header = {"name": "points-index", "grid": "0" * 64, cachedir.INDEX_CONFIG_KEY: str(mine)}
    (directory / INDEX_NAME).write_bytes(MAGIC + json.dumps(header).encode() + b"\n")
    monkeypatch.chdir(tmp_path)
    (entry,) = cachedir.list_caches(tmp_path / "results", [])
    assert entry.owners == (str(mine),)
    assert main(["cache", "clean", str(tmp_path / "results"), "--dry-run"]) == 0
    assert "would remove 0 stale caches" in capsys.readouterr().out
    mine.unlink()  # the config is gone: nothing owns the cache
    assert main(["cache", "clean", str(tmp_path / "results")]) == 0
    assert "removed 1 stale caches" in capsys.readouterr().out and not directory.exists()


def test_through_a_linked_cache_folder_the_results_beside_its_target_still_own_it(tmp_path, monkeypatch):
    """other/.cache links to results/.cache: cleaning `other` kept nothing a results file
    in results/ named (they were looked for beside the link only)."""
    output = tmp_path / "results" / "mine.parquet"
    mine = tmp_path / "my" / "mine.yaml"
    mine.parent.mkdir()
    mine.write_text(yaml.safe_dump({"study": "mine", "grid": {"lam": {"values": [1.0, 2.0]}}, "output": str(output)}))
    config = load_config(mine)
    mine.unlink()  # no config owns it: only the results file
    directory = cache_directory(config)
    directory.mkdir(parents=True)
    (directory / "chunk-0000000000-0000000002.chunk").write_bytes(MAGIC + b"x" * 100)
    _results_file(output, config)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / ".cache").symlink_to(tmp_path / "results" / ".cache")
    (tmp_path / "configs").mkdir()
    monkeypatch.chdir(tmp_path)
    (entry,) = cachedir.list_caches(tmp_path / "other", [])
    assert not entry.stale and entry.owners == (str(output),)
    assert main(["cache", "clean", str(tmp_path / "other")]) == 0 and directory.exists()
