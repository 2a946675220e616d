"""Observers: feature accumulators fed by the integrator after every step.

Each holds O(N) (or O(N x windows)) arrays, never the trajectory itself, except
``Recorder``, which keeps a decimated trajectory for single runs and plots. An
observer is created for one ``integrate`` call; trajectories that are frozen
(escaped) or finished are passed unchanged, which leaves every accumulator as it was.
"""

from __future__ import annotations

import numpy as np

from pipeline.integrate import Schedule


def _amplitude(y: np.ndarray) -> np.ndarray:
    """max(|q1|, |q2|) per trajectory (rad): the envelope's amplitude measure."""
    return np.maximum(np.abs(y[0]), np.abs(y[1]))


def _first_step_at(schedule: Schedule, fraction: float) -> np.ndarray:
    """Per trajectory, the first step (1-based) at or after ``fraction`` of the run."""
    return np.maximum(np.ceil(fraction * schedule.n_steps).astype(np.int64), 1)


class Envelope:
    """Running maximum of max(|q1|, |q2|) in ``n_windows`` equal windows of each run.

    ``result()["envelope"]`` has shape (n_windows, N), rad; window 0 includes the
    initial state. The state at the end of step k (time k dt) belongs to window
    floor((k W - 1) / n_steps): window w holds the times in (w T/W, (w + 1) T/W]
    (engine_numba mirrors this formula). Windows merge exactly (max of maxima), so features can coarsen
    them to any multiple of the window length afterwards.
    """

    def __init__(self, n_windows: int = 256):
        self.n_windows = n_windows

    def start(self, y0: np.ndarray, schedule: Schedule) -> None:
        n = y0.shape[1]
        self.schedule = schedule
        self.envelope = np.zeros((self.n_windows, n))
        self.envelope[0] = _amplitude(y0)
        self._columns = np.arange(n)
        self._uniform = schedule.uniform

    def update(self, step: int, t: np.ndarray, y: np.ndarray, amplitude: np.ndarray | None = None) -> None:
        if amplitude is None:
            amplitude = _amplitude(y)
        if self._uniform:
            window = min((step * self.n_windows - 1) // int(self.schedule.n_steps[0]), self.n_windows - 1)
            np.maximum(self.envelope[window], amplitude, out=self.envelope[window])
        else:
            window = np.minimum((step * self.n_windows - 1) // self.schedule.n_steps, self.n_windows - 1)
            flat = self.envelope.reshape(-1)
            index = window * self.envelope.shape[1] + self._columns
            flat[index] = np.maximum(flat[index], amplitude)

    def result(self) -> dict[str, np.ndarray]:
        return {"envelope": self.envelope, "window_length": self.schedule.t_end / self.n_windows}


class TailMaximum:
    """max |q1| and max |q2| (rad) over the last ``fraction`` of each run."""

    def __init__(self, fraction: float = 0.1):
        self.fraction = fraction

    def start(self, y0: np.ndarray, schedule: Schedule) -> None:
        n = y0.shape[1]
        self.first = _first_step_at(schedule, 1.0 - self.fraction)
        self.first_all = int(self.first.min())
        self._uniform = bool(np.all(self.first == self.first_all))
        self.amplitude = np.zeros((2, n))
        self._magnitude = np.empty((2, n))

    def update(self, step: int, t: np.ndarray, y: np.ndarray, amplitude: np.ndarray | None = None) -> None:
        if step < self.first_all:
            return
        np.abs(y[:2], out=self._magnitude)
        if not self._uniform:
            self._magnitude *= step >= self.first  # zero before each run's own tail
        np.maximum(self.amplitude, self._magnitude, out=self.amplitude)

    def result(self) -> dict[str, np.ndarray]:
        return {"amplitude_q1": self.amplitude[0], "amplitude_q2": self.amplitude[1]}


class ZeroCrossings:
    """Upward zero crossings of q1 after ``fraction`` of the run: their count and the
    first and last crossing times (s, linearly interpolated within the step)."""

    def __init__(self, fraction: float = 0.5):
        self.fraction = fraction

    def start(self, y0: np.ndarray, schedule: Schedule) -> None:
        n = y0.shape[1]
        self.first = _first_step_at(schedule, self.fraction)
        self.first_all = int(self.first.min())
        self._uniform = bool(np.all(self.first == self.first_all))
        self._below, self._above = np.empty(n, bool), np.empty(n, bool)
        self.dt = schedule.dt
        self.previous = y0[0].copy()
        self.count = np.zeros(n, dtype=np.int64)
        self.first_time = np.full(n, np.nan)
        self.last_time = np.full(n, np.nan)

    def update(self, step: int, t: np.ndarray, y: np.ndarray, amplitude: np.ndarray | None = None) -> None:
        q1 = y[0]
        if step >= self.first_all:
            crossed = np.less(self.previous, 0.0, out=self._below)
            crossed &= np.greater_equal(q1, 0.0, out=self._above)
            if not self._uniform:
                crossed &= step >= self.first
            if crossed.any():
                fraction = self.previous[crossed] / (self.previous[crossed] - q1[crossed])
                when = t[crossed] - self.dt[crossed] * (1.0 - fraction)
                self.last_time[crossed] = when
                fresh = crossed.copy()
                fresh[crossed] = self.count[crossed] == 0
                self.first_time[fresh] = when[self.count[crossed] == 0]
                self.count[crossed] += 1
        self.previous[:] = q1

    def result(self) -> dict[str, np.ndarray]:
        with np.errstate(invalid="ignore", divide="ignore"):
            period = np.where(
                self.count >= 2, (self.last_time - self.first_time) / np.maximum(self.count - 1, 1), np.nan
            )
        return {"period": period, "crossings": self.count}


class Recorder:
    """The trajectory itself, every ``stride``-th step: ``t`` (M, N) s and ``y`` (M, 4, N).

    Meant for single runs and plots; a sweep never records."""

    def __init__(self, stride: int = 1):
        self.stride = stride

    def start(self, y0: np.ndarray, schedule: Schedule) -> None:
        self.times = [np.zeros(y0.shape[1])]
        self.states = [y0.copy()]

    def update(self, step: int, t: np.ndarray, y: np.ndarray, amplitude: np.ndarray | None = None) -> None:
        if step % self.stride == 0:
            self.times.append(t.copy())
            self.states.append(y.copy())

    def result(self) -> dict[str, np.ndarray]:
        return {"t": np.array(self.times), "y": np.array(self.states)}
