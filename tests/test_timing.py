"""The idle breakdown of a sweep's workers, counted by hand from stated timings."""

from __future__ import annotations

import pytest

from pipeline.study.timing import PARTS, ChunkClock, ChunkTiming, idle_breakdown


def _timing(worker: str, start: float, stop: float, cpu: float | None = None) -> ChunkTiming:
    return ChunkTiming(f"{worker}-{start}", worker, start, stop, stop - start if cpu is None else cpu)


def test_parts_of_two_workers_by_hand():
    """Sweep from 0 to 8 s. Worker a: chunks [1, 3] and [3.5, 6] (startup 1, gap 0.5,
    busy 4.5, no tail, 2 s after the last chunk of all at 6); worker b: [1.5, 4] and
    [4, 5] (startup 1.5, no gap, busy 3.5, tail 1 behind a, 2 after); b's first chunk
    ran 2.5 s on 1.5 s of CPU (1 s descheduled)."""
    timings = [_timing("a", 3.5, 6.0), _timing("b", 1.5, 4.0, cpu=1.5), _timing("a", 1.0, 3.0), _timing("b", 4.0, 5.0)]
    parts = idle_breakdown(timings, 0.0, 8.0)
    expected = {"startup": 2.5, "gaps": 0.5, "tail_others": 1.0, "after_compute": 4.0, "busy": 8.0, "descheduled": 1.0}
    for part, seconds in expected.items():
        assert parts[part] == pytest.approx(seconds / 16.0, abs=1e-15), part
    assert parts["workers"] == 2 and parts["tail_s"] == pytest.approx(1.0)
    assert sum(parts[part] for part in PARTS) == pytest.approx(1.0)


def test_no_chunk_no_breakdown():
    assert idle_breakdown([], 0.0, 1.0) == {}


def test_a_clock_names_its_worker_and_orders_its_times():
    clock = ChunkClock("chunk-x")
    timing = clock.done()
    assert timing.name == "chunk-x" and timing.start <= timing.stop and timing.cpu >= 0
    assert timing.worker.split(":")[0].isdigit()
