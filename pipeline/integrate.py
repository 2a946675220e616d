"""Fixed-step Runge-Kutta over a batch of trajectories at once (the numpy engine).

Every trajectory n has its own step ``dt[n]`` and step count ``n_steps[n]``
(``Schedule``); all are advanced together by array operations, never by a Python
loop over trajectories. After each step the new state is handed to observers that
accumulate features as the run goes (``pipeline.observers``), so memory stays
O(N) whatever the number of steps.

A trajectory that leaves the escape radius or becomes non-finite is frozen at its
last good state and flagged with its escape time; it can neither poison its
neighbours nor raise floating-point warnings.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from pipeline.model import MODELS, Parameters, accelerations
from pipeline.tableau import RK4, ButcherTableau


@dataclass(frozen=True)
class Schedule:
    """Per-trajectory time grid: ``n_steps[n]`` steps of ``dt[n]`` seconds, ending at
    ``t_end[n] = n_steps[n] * dt[n]`` (the requested end to within rounding)."""

    dt: np.ndarray
    n_steps: np.ndarray

    @classmethod
    def from_step(cls, t_end: float | np.ndarray, dt: float | np.ndarray) -> Schedule:
        """The largest steps not above ``dt`` that land on ``t_end`` (both s) to within
        rounding: n = ceil(t_end / dt) steps of t_end / n."""
        t_end, dt = np.broadcast_arrays(np.asarray(t_end, np.float64), np.asarray(dt, np.float64))
        n_steps = np.maximum(np.ceil(t_end / dt * (1.0 - 1e-12)), 1).astype(np.int64)
        return cls(dt=np.ascontiguousarray(t_end / n_steps), n_steps=np.ascontiguousarray(n_steps))

    @property
    def t_end(self) -> np.ndarray:
        return self.dt * self.n_steps

    @property
    def uniform(self) -> bool:
        """True when every trajectory shares one step and one step count."""
        return bool(np.all(self.dt == self.dt[0]) and np.all(self.n_steps == self.n_steps[0]))

    def for_batch(self, n: int) -> Schedule:
        """This schedule broadcast to n trajectories (a scalar schedule serves all)."""
        if self.dt.shape == (n,) and self.n_steps.shape == (n,):
            return self
        dt, n_steps = np.broadcast_to(self.dt, (n,)), np.broadcast_to(self.n_steps, (n,))
        return Schedule(np.ascontiguousarray(dt), np.ascontiguousarray(n_steps))

    def take(self, index: np.ndarray | slice) -> Schedule:
        return Schedule(np.ascontiguousarray(self.dt[index]), np.ascontiguousarray(self.n_steps[index]))


class Observer(Protocol):
    """Accumulates features of a batch while it is integrated."""

    def start(self, y0: np.ndarray, schedule: Schedule) -> None: ...

    def update(self, step: int, t: np.ndarray, y: np.ndarray) -> None:
        """Called after step ``step`` (1-based) with the times ``t`` (N,) and states
        ``y`` (4, N). Frozen or finished trajectories are passed unchanged."""

    def result(self) -> dict[str, np.ndarray]: ...


@dataclass(frozen=True)
class Outcome:
    """Final state (4, N), escape time (s, NaN where the run stayed inside) and the
    schedule that was run."""

    y: np.ndarray
    escape_time: np.ndarray
    schedule: Schedule

    @property
    def escaped(self) -> np.ndarray:
        return np.isfinite(self.escape_time)


def rk_step(
    model_name: str,
    params: Parameters,
    y: np.ndarray,
    dt: np.ndarray,
    tableau: ButcherTableau = RK4,
) -> np.ndarray:
    """One explicit Runge-Kutta step of every trajectory; returns the new (4, N) state."""
    model = MODELS[model_name]
    slopes = np.empty((tableau.stages, 4, y.shape[1]))
    for i, row in enumerate(tableau.a):
        stage = y.copy()
        for a_ij, k_j in zip(row, slopes, strict=False):
            if a_ij:
                stage += (a_ij * dt) * k_j
        slopes[i, 0] = stage[2]
        slopes[i, 1] = stage[3]
        slopes[i, 2], slopes[i, 3] = accelerations(model, params, stage)
    increment = np.zeros_like(y)
    for b_i, k_i in zip(tableau.b, slopes, strict=True):
        increment += b_i * k_i
    return y + dt * increment


def integrate(
    model_name: str,
    params: Parameters,
    y0: np.ndarray,
    schedule: Schedule,
    observers: Sequence[Observer] = (),
    escape_radius: float = np.inf,
    tableau: ButcherTableau = RK4,
) -> Outcome:
    """Advance the batch ``y0`` (4, N) through ``schedule`` with RK4.

    ``escape_radius`` (rad) bounds max(|q1|, |q2|); a trajectory beyond it, or with a
    non-finite state, is frozen at its last state inside and its escape time (s, the
    end of the step that left) recorded.
    """
    if model_name not in MODELS:
        raise ValueError(f"unknown model {model_name!r}; allowed: {sorted(MODELS)}")
    y = np.array(y0, dtype=np.float64, order="C", copy=True)
    n = y.shape[1]
    schedule = schedule.for_batch(n)
    escape_time = np.full(n, np.nan)
    dt = schedule.dt
    uniform = schedule.uniform
    last_step = int(schedule.n_steps.max()) if n else 0
    for observer in observers:
        observer.start(y, schedule)
    with np.errstate(all="ignore"):
        for step in range(1, last_step + 1):
            y_new = rk_step(model_name, params, y, dt, tableau)
            inside = np.isfinite(y_new).all(axis=0) & (np.maximum(np.abs(y_new[0]), np.abs(y_new[1])) <= escape_radius)
            running = np.isnan(escape_time)
            if not uniform:
                running &= step <= schedule.n_steps
            t = dt * step
            left = running & ~inside
            escape_time[left] = t[left]
            keep = running & inside
            if keep.all():
                y = y_new
            else:
                y[:, keep] = y_new[:, keep]
            for observer in observers:
                observer.update(step, np.minimum(t, schedule.t_end), y)
    return Outcome(y=y, escape_time=escape_time, schedule=schedule)
