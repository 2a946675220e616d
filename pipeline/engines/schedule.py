"""Per-trajectory time grids: how many steps of which size each run takes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
