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

    def update(self, step: int, t: np.ndarray, y: np.ndarray, amplitude: np.ndarray | None = None) -> None:
        """Called after step ``step`` (1-based) with the times ``t`` (N,) and states
        ``y`` (4, N), and max(|q1|, |q2|) of ``y`` when the caller has it (the
        integrator computes it for the escape test anyway). Frozen or finished
        trajectories are passed unchanged."""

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
    """One explicit Runge-Kutta step of every trajectory, written plainly from the
    model's equations; returns the new (4, N) state. The reference for ``_Stepper``."""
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


def _compact(values: np.ndarray) -> np.ndarray | float:
    """A per-trajectory coefficient as a Python float when the whole batch shares it
    (scalar ufunc operands are cheaper than broadcast arrays)."""
    return float(values[0]) if values.size and np.all(values == values[0]) else values


class _Stepper:
    """The lean form of ``rk_step``: every buffer allocated once per batch, every
    ufunc writing into one with ``out=``, so the step loop allocates nothing.

    It evaluates the same equations as ``pipeline.model.accelerations`` (the tests
    hold them equal), rearranged to share terms: with w = mu beta (v1 - v2) + c kappa d,
    r2 = s v1^2 + w and r1 = lam c f - s v2^2 - w - c q1 - mu v1. Coefficients that
    the whole batch shares are used as scalars.
    """

    def __init__(self, model_name: str, params: Parameters, dt: np.ndarray, tableau: ButcherTableau):
        n = len(params)
        self.exact = model_name == "exact"
        self.lam_c = _compact(params.lam * params.c)
        self.mu = _compact(params.mu)
        self.mu_beta = _compact(params.mu * params.beta)
        self.c = _compact(params.c)
        self.c_kappa = _compact(params.c * params.kappa)
        self.gamma = _compact(params.gamma)
        self.gravity = bool(np.any(params.gamma != 0))
        step = _compact(dt)
        # (a_ij dt) per stage and term, and (b_i dt): per-trajectory step sizes.
        self.stage_weights = [[(j, a_ij * step) for j, a_ij in enumerate(row) if a_ij] for row in tableau.a]
        self.final_weights = [b_i * step for b_i in tableau.b]
        self.slopes = np.empty((tableau.stages, 4, n))
        self.stage = np.empty((4, n))
        self.scratch = np.empty((4, n))
        self.work = np.empty((8, n))

    def accelerations_into(self, y: np.ndarray, out: np.ndarray) -> None:
        """(q1'', q2'') of the states ``y`` into ``out`` (2, N)."""
        q1, q2, v1, v2 = y
        d, m12, s, f, w, r1, r2, tmp = self.work
        np.subtract(q1, q2, out=d)
        if self.exact:
            np.cos(d, out=m12)
            np.sin(d, out=s)
            f = s
        else:  # m12 = 1 - d^2 / 2, s = d, f = d (1 - d^2 / 6)
            np.multiply(d, d, out=tmp)
            np.multiply(tmp, -0.5, out=m12)
            m12 += 1.0
            np.multiply(tmp, -1.0 / 6.0, out=f)
            f += 1.0
            f *= d
            s = d
        np.subtract(v1, v2, out=w)
        w *= self.mu_beta
        np.multiply(d, self.c_kappa, out=tmp)
        w += tmp
        np.multiply(v1, v1, out=r2)
        r2 *= s
        r2 += w
        np.multiply(f, self.lam_c, out=r1)
        np.multiply(v2, v2, out=tmp)
        tmp *= s
        r1 -= tmp
        r1 -= w
        np.multiply(q1, self.c, out=tmp)
        r1 -= tmp
        np.multiply(v1, self.mu, out=tmp)
        r1 -= tmp
        if self.gravity:
            g = np.sin if self.exact else np.positive
            g(q1, out=tmp)
            tmp *= self.gamma
            tmp *= 3.0
            r1 += tmp
            g(q2, out=tmp)
            tmp *= self.gamma
            r2 += tmp
        # a1 = (r1 - m12 r2) / det, a2 = (3 r2 - m12 r1) / det, det = 3 - m12^2
        a1, a2 = out
        np.multiply(m12, m12, out=tmp)
        np.subtract(3.0, tmp, out=tmp)
        np.multiply(m12, r2, out=a1)
        np.subtract(r1, a1, out=a1)
        a1 /= tmp
        np.multiply(m12, r1, out=a2)
        r2 *= 3.0
        np.subtract(r2, a2, out=a2)
        a2 /= tmp

    def step(self, y: np.ndarray, out: np.ndarray) -> None:
        """One step from ``y`` into ``out`` (both (4, N))."""
        stage, scratch, slopes = self.stage, self.scratch, self.slopes
        for i, terms in enumerate(self.stage_weights):
            source = y
            if terms:
                (j, weight), *rest = terms
                np.multiply(slopes[j], weight, out=stage)
                stage += y
                for j, weight in rest:
                    np.multiply(slopes[j], weight, out=scratch)
                    stage += scratch
                source = stage
            slopes[i, :2] = source[2:]
            self.accelerations_into(source, slopes[i, 2:])
        np.multiply(slopes[0], self.final_weights[0], out=out)
        out += y
        for weight, slope in zip(self.final_weights[1:], slopes[1:], strict=True):
            np.multiply(slope, weight, out=scratch)
            out += scratch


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
    stepper = _Stepper(model_name, params, dt, tableau)
    y_new = np.empty_like(y)
    amplitude, check = np.empty(n), np.empty(n)
    inside, finite, running = np.empty(n, bool), np.empty(n, bool), np.ones(n, bool)
    t = np.empty(n)
    for observer in observers:
        observer.start(y, schedule)
    with np.errstate(all="ignore"):
        for step in range(1, last_step + 1):
            stepper.step(y, y_new)
            # Inside: max(|q1|, |q2|) <= radius (False for NaN) and finite velocities.
            np.abs(y_new[0], out=amplitude)
            np.abs(y_new[1], out=check)
            np.maximum(amplitude, check, out=amplitude)
            np.less_equal(amplitude, escape_radius, out=inside)
            np.add(y_new[2], y_new[3], out=check)
            np.isfinite(check, out=finite)
            inside &= finite
            np.multiply(dt, step, out=t)
            if not uniform:
                running &= step <= schedule.n_steps
            if inside.all() and running.all():
                y, y_new = y_new, y
            else:
                left = running & ~inside
                escape_time[left] = t[left]
                keep = running & inside
                y[:, keep] = y_new[:, keep]
                running &= ~left
                np.maximum(np.abs(y[0]), np.abs(y[1]), out=amplitude)  # of the frozen states too
            if not uniform:
                np.minimum(t, schedule.t_end, out=t)
            for observer in observers:
                observer.update(step, t, y, amplitude)
    return Outcome(y=y, escape_time=escape_time, schedule=schedule)
