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
