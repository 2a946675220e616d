"""Worker processes end when the sweep that started them dies (SIGKILL leaves no
orphans), and the command line bounds n_jobs with one line, exit 2."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
import yaml

from pipeline.cli import main
from pipeline.study.sweep import WATCH_SECONDS, job_limit

#: Seconds the orphan check waits at most (a liveness bound, generous for a loaded
#: machine: the watchdog acts within WATCH_SECONDS).
GRACE_SECONDS = 60.0

SCRIPT = textwrap.dedent(
    """
    import json, sys, time
    import psutil
    from pipeline.study.config import config_from_dict
    from pipeline.study.sweep import run_sweep

    data = json.loads(sys.argv[1])

    def report_and_hang(chunk):
        children = psutil.Process().children(recursive=True)
        print(json.dumps([child.pid for child in children]), flush=True)
        time.sleep(600)

    run_sweep(config_from_dict(data), progress=False, on_chunk=report_and_hang)
    """
)


def _gone(psutil, pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


@pytest.mark.slow
@pytest.mark.skipif(sys.platform != "linux", reason="process tree checks via psutil on Linux")
def test_loky_workers_end_when_the_sweep_is_killed(smoke_dict, tmp_path):
    psutil = pytest.importorskip("psutil")
    data = {**smoke_dict, "run": {"chunk_size": 1, "n_jobs": 2, "backend": "loky"}}
    sweep = subprocess.Popen(
        [sys.executable, "-c", SCRIPT, json.dumps(data)], stdout=subprocess.PIPE, text=True, cwd=tmp_path
    )
    try:
        line = sweep.stdout.readline()
        children = json.loads(line)
        assert children, "the loky sweep started no worker processes"
        time.sleep(4 * WATCH_SECONDS)  # every worker has taken a chunk (6 chunks, 2 workers)
    finally:
        sweep.send_signal(signal.SIGKILL)
        sweep.wait()
    deadline = time.monotonic() + GRACE_SECONDS
    while time.monotonic() < deadline and not all(_gone(psutil, pid) for pid in children):
        time.sleep(0.2)
    alive = [pid for pid in children if not _gone(psutil, pid)]
    for pid in alive:  # never leave them behind, even when the test fails
        os.kill(pid, signal.SIGKILL)
    assert not alive, f"processes {alive} outlived the killed sweep"


def test_the_command_line_refuses_n_jobs_beyond_the_machine(smoke_dict, tmp_path, capsys):
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(smoke_dict))
    for n_jobs in (str(job_limit() + 1), "1000000000000"):
        assert main(["sweep", str(path), "--quiet", "--n-jobs", n_jobs]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "run.n_jobs" in err and "Traceback" not in err


@pytest.mark.slow
def test_an_error_while_writing_rows_stops_the_workers(smoke_dict, tmp_path, monkeypatch):
    """The rows are written while the workers compute: when writing fails (a full
    disk), the pool is closed with the rows' generator, so no worker goes on writing
    chunks into the cache after run_sweep has raised and released its lock."""
    from pipeline.study import store, sweep
    from pipeline.study.config import config_from_dict

    written = {"tables": 0}
    write = store.ResultsWriter.write

    def full_disk(self, table):
        written["tables"] += 1
        if written["tables"] == 2:
            raise OSError(28, "No space left on device (simulated)")
        return write(self, table)

    monkeypatch.setattr(sweep.ResultsWriter, "write", full_disk)
    study = {
        **smoke_dict,
        "grid": {"lam": {"start": 0.5, "stop": 6.25, "num": 24}, "mu": {"values": [0.1]}},
        "solver": {"t_end": 40000, "engine": "auto"},  # fast chunks: an unstopped pool runs ahead
        "run": {"chunk_size": 1, "n_jobs": 2, "backend": "loky"},
        "output": str(tmp_path / "r.parquet"),
    }
    config = config_from_dict(study)
    try:
        sweep.run_sweep(config, progress=False)
    except OSError as error:
        raised = error  # kept with its traceback (and run_sweep's frame), as a notebook keeps it
    assert "No space left" in str(raised)
    folder = sweep.cache_directory(config)
    at_error = len(list(folder.glob("*.chunk")))
    time.sleep(4.0)  # unstopped, the pool writes most of the other chunks by now (3 -> 25 measured)
    assert len(list(folder.glob("*.chunk"))) == at_error < 24
    assert not (tmp_path / "r.parquet").exists() and raised.__traceback__ is not None


@pytest.mark.slow  # two real sweeps in fresh interpreters, loky workers: ~10 s
@pytest.mark.parametrize("backend", ["loky", "sequential"])
def test_sigterm_after_a_chunk_keeps_it_says_so_and_a_rerun_resumes(tmp_path, backend):
    """`pipeline sweep` sent SIGTERM (not its workers: what `kill PID` does) once its
    first chunk is in the cache: one line saying how many chunks it kept, exit 143
    (128 + SIGTERM), no traceback and none of loky's resource_tracker warnings of a
    pool left behind; the rerun takes those chunks from the cache (the files untouched)
    and computes only the others."""
    import re

    from pipeline.study.config import load_config
    from pipeline.study.sweep import cache_directory

    data = {
        "study": "terminated",
        "grid": {"lam": {"values": [1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7]}, "mu": {"values": [2.0]}},
        "solver": {"t_end": 200, "engine": "numpy"},  # below lam_cr(2) = 41/28 + 2: damped, stable
        "run": {"chunk_size": 1, "n_jobs": 2 if backend == "loky" else 1, "backend": backend},
        "output": str(tmp_path / "out" / "t.parquet"),
    }
    path = tmp_path / "t.yaml"
    path.write_text(yaml.safe_dump(data))
    cache = cache_directory(load_config(path))
    command = [sys.executable, "-m", "pipeline", "sweep", str(path), "--quiet"]
    sweep = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        deadline = time.monotonic() + GRACE_SECONDS
        while not list(cache.glob("chunk-*.chunk")) and sweep.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sweep.poll() is None, "the sweep ended before its first chunk was seen"
        sweep.send_signal(signal.SIGTERM)
        out, err = sweep.communicate(timeout=GRACE_SECONDS)
    finally:
        if sweep.poll() is None:
            sweep.kill()
            sweep.wait()
    assert sweep.returncode == 143, err
    assert out == "" and len(err.splitlines()) == 1, err
    said = re.fullmatch(r"pipeline: interrupted; kept (\d+) of 8 chunks; a rerun resumes from them\n", err)
    assert said, err
    kept = sorted(cache.glob("chunk-*.chunk"))
    assert 1 <= int(said[1]) == len(kept) < 8
    stamps = {chunk.name: (chunk.stat().st_mtime_ns, chunk.read_bytes()) for chunk in kept}
    rerun = subprocess.run(command, capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert rerun.returncode == 0, rerun.stderr
    assert f"(chunks: {8 - len(kept)} computed, 0 made whole of reused rows, {len(kept)} cached)" in rerun.stdout
    assert {name: (cache / name).stat().st_mtime_ns for name in stamps} == {n: s[0] for n, s in stamps.items()}
    assert all((cache / name).read_bytes() == stamp[1] for name, stamp in stamps.items())
