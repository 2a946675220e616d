"""Where a sweep's worker time goes: each computed chunk's start and stop, and the
idle fractions of the workers that follow from them.

A worker records, around each chunk it computes (the run and the storing of its
file), ``time.monotonic()`` (CLOCK_MONOTONIC on Linux: one clock for every process
of the machine, so worker and parent times compare) and the CPU seconds of the
computing thread (``time.thread_time``). From those and the sweep's own start and
end, ``idle_breakdown`` splits each worker's share of the wall time (s) into

* ``startup``: before its first chunk (the parent's checks and kernel loading, the
  dispatch, the worker's imports and first calls);
* ``gaps``: between its chunks (dispatch latency: result polling, batching);
* ``tail_others``: after its last chunk while another worker still computes (the
  tail: chunks of unequal cost, the last ones on one worker);
* ``after_compute``: after the last chunk of any worker, to the sweep's end (the
  parent's serial work: checking and writing the rows left, committing the file);
* ``busy``: computing chunks; of that, ``descheduled`` = busy - CPU of the thread
  (runnable or blocked but not running: another process on its core).

Every part is a fraction of the wall time; per worker, startup + gaps + tail_others
+ after_compute + busy = 1. Pure arithmetic on recorded numbers: no clock is read
here except by ``ChunkClock``.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass

#: The parts of a worker's wall time, in the order ``idle_breakdown`` reports them.
PARTS: tuple[str, ...] = ("startup", "gaps", "tail_others", "after_compute", "busy")


@dataclass(frozen=True)
class ChunkTiming:
    """One computed chunk: its name, the worker that computed it (process id and
    thread), its start and stop (``time.monotonic``, s) and the CPU seconds of the
    computing thread meanwhile."""

    name: str
    worker: str
    start: float
    stop: float
    cpu: float


class ChunkClock:
    """Times one chunk in the worker computing it: ``clock = ChunkClock(name)``,
    compute, then ``clock.done()`` gives its ChunkTiming."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.start = time.monotonic()
        self.cpu = time.thread_time()

    def done(self) -> ChunkTiming:
        worker = f"{os.getpid()}:{threading.get_ident()}"
        return ChunkTiming(self.name, worker, self.start, time.monotonic(), time.thread_time() - self.cpu)


def idle_breakdown(timings: Iterable[ChunkTiming], began: float, ended: float) -> dict[str, float]:
    """The parts (PARTS, and ``descheduled``) of the workers' wall time, each the mean
    over the workers of its fraction of the sweep's wall time ``ended - began`` (s,
    the same clock as the timings), plus ``workers`` (how many computed chunks) and
    ``tail_s`` (seconds from the first worker's last stop to the last one's).
    Empty when no chunk was computed."""
    by_worker: dict[str, list[ChunkTiming]] = {}
    for timing in timings:
        by_worker.setdefault(timing.worker, []).append(timing)
    wall = ended - began
    if not by_worker or wall <= 0:
        return {}
    last_stop = max(t.stop for runs in by_worker.values() for t in runs)
    totals = dict.fromkeys((*PARTS, "descheduled"), 0.0)
    own_last: list[float] = []
    for runs in by_worker.values():
        runs.sort(key=lambda t: t.start)
        busy = sum(t.stop - t.start for t in runs)
        totals["startup"] += runs[0].start - began
        totals["gaps"] += sum(b.start - a.stop for a, b in zip(runs, runs[1:], strict=False))
        totals["tail_others"] += last_stop - runs[-1].stop
        totals["after_compute"] += ended - last_stop
        totals["busy"] += busy
        totals["descheduled"] += max(busy - sum(t.cpu for t in runs), 0.0)
        own_last.append(runs[-1].stop)
    n = len(by_worker)
    shares = {part: value / (n * wall) for part, value in totals.items()}
    return {**shares, "workers": float(n), "tail_s": last_stop - min(own_last)}
