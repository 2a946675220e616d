"""One point end to end (pipeline.study.single): the summary says the engine that ran
it, and the recorded trajectory comes from that same engine: numpy's Recorder, or
the compiled flow driven through the Recorder's records (``recorded_path``)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.api import point_config
from pipeline.engines.schedule import Schedule
from pipeline.study import single
from pipeline.study.simulate import RECORD_POINTS


def counter(y, steps, record):
    """A flow whose every step adds 1 to the state: after k steps from y0 the state is
    y0 + k (a hand count), and its path the last record + 1 of those."""
    path = y[None] + np.arange(steps - record, steps + 1)[:, None, None] if record else np.empty((0, *y.shape))
    return y + steps, path


@pytest.mark.parametrize("n_steps", [7, RECORD_POINTS, 3 * RECORD_POINTS + 5])
def test_the_records_are_the_recorders_steps(n_steps):
    """The start, then every stride-th step (stride ceil(n / RECORD_POINTS)), at times
    min(k stride dt, t_end), as observers.Recorder records them."""
    schedule = Schedule(np.array([0.5]), np.array([n_steps]))
    times, states = single.recorded_path(counter, np.zeros((4, 1)), schedule)
    stride = -(-n_steps // RECORD_POINTS)
    steps = np.arange(n_steps // stride + 1) * stride
    np.testing.assert_array_equal(states, np.repeat(steps[:, None], 4, axis=1).astype(float))
    np.testing.assert_array_equal(times, 0.5 * steps)


def test_few_calls_record_a_long_run(monkeypatch):
    """The flow is called on as many records at a time as RECORD_CALL_VALUES allows,
    not once per record (a Python call per record cost 0.15-0.35 ms)."""
    calls = []

    def counted(y, steps, record):
        calls.append(steps)
        return counter(y, steps, record)

    monkeypatch.setattr(single, "RECORD_CALL_VALUES", 4 * 1000)
    times, states = single.recorded_path(counted, np.zeros((4, 1)), Schedule(np.array([0.1]), np.array([2500])))
    assert calls == [1000, 1000, 500] and states[-1, 0] == 2500.0 and times.size == 2501


@pytest.mark.parametrize("escape_step", [1, 6, 40, 41])
def test_a_run_that_escaped_holds_its_last_state_inside(escape_step):
    """Escaped at step e (the classified run's escape_time / dt): records at steps below
    e are integrated states, the rest hold the state after e - 1 steps, as the
    Recorder's frozen run; nothing past it is integrated."""
    calls = []

    def counted(y, steps, record):
        calls.append(steps)
        return counter(y, steps, record)

    n_steps = 3 * RECORD_POINTS  # stride 3
    schedule = Schedule(np.array([1.0]), np.array([n_steps]))
    _, states = single.recorded_path(counted, np.zeros((2, 1)), schedule, escape_step)
    steps = np.arange(n_steps // 3 + 1) * 3
    np.testing.assert_array_equal(states[:, 0], np.minimum(steps, escape_step - 1).astype(float))
    assert sum(calls) == escape_step - 1


def test_the_summary_names_the_engine_that_ran_it():
    config = point_config({}, {"lam": 1.0, "mu": 0.5}, {}, {"t_end": 20, "t_max": 20, "engine": "numpy"})
    summary, t, y = single.run_point(config)
    assert summary["engine"] == "numpy" and t[0] == 0.0 and t[-1] == summary["t_end_used"] and y.shape[1] == 4


@pytest.mark.slow  # compiles (or loads) the numba kernels of both ziegler variants
@pytest.mark.parametrize(
    ("variant", "values"),
    [("cubic", {"lam": 1.0, "mu": 0.5}), ("exact", {"lam": 15.0, "mu": 0.1})],  # a damped decay; an escape
)
def test_numba_runs_and_records_as_numpy_does(variant, values):
    """The same point with each engine: the same label and summary numbers (1e-9
    relative, the engines' rule) and the same recorded trajectory, to 1e-9 of its
    largest value (states cross zero), frozen alike after an escape."""
    runs = {}
    for engine in ("numpy", "numba"):
        solver = {"t_end": 100, "t_max": 100, "engine": engine}
        runs[engine] = single.run_point(point_config({"variant": variant}, values, {}, solver))
    (numpy_summary, numpy_t, numpy_y), (numba_summary, numba_t, numba_y) = runs["numpy"], runs["numba"]
    assert numba_summary["engine"] == "numba" and numba_summary["label"] == numpy_summary["label"]
    for key, value in numpy_summary.items():
        if isinstance(value, float):
            np.testing.assert_allclose(numba_summary[key], value, rtol=1e-9, atol=1e-300, err_msg=key)
    np.testing.assert_array_equal(numba_t, numpy_t)
    np.testing.assert_allclose(numba_y, numpy_y, rtol=0, atol=1e-9 * np.abs(numpy_y).max())
    if variant == "exact":
        assert numpy_summary["escape_time"] is not None and np.all(numba_y[-1] == numba_y[-2])


def test_the_trajectory_file_carries_units_as_a_results_file_does():
    """Each column's unit and description in its Parquet field metadata (t s, q rad,
    v rad/s), as store.to_table writes them; the summary stays in the metadata."""
    import io

    import pandas as pd
    import pyarrow.parquet as pq

    frame = pd.DataFrame({"t": [0.0, 0.1], "q1": [0.01, 0.02], "q2": [0.0, 0.0], "v1": [0.1, 0.1], "v2": [0.0, 0.0]})
    schema = pq.read_schema(io.BytesIO(single._trajectory_parquet(frame, {"label": "stable"})))
    units = {field.name: field.metadata[b"unit"].decode() for field in schema}
    assert units == {"t": "s", "q1": "rad", "q2": "rad", "v1": "rad/s", "v2": "rad/s"}
    assert all(field.metadata[b"description"] for field in schema) and b"pipeline" in schema.metadata
    with pytest.raises(ValueError, match="allowed"):
        single.trajectory_fields(["t", "x"])
