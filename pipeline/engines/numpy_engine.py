"""Fixed-step Runge-Kutta over a batch of trajectories at once (the numpy engine).

Every trajectory n has its own step ``dt[n]`` and step count ``n_steps[n]``
(``Schedule``); all are advanced together by array operations, never by a Python
loop over trajectories. After each step the new state is handed to observers that
accumulate features as the run goes (``pipeline.engines.observers``), so memory stays
O(N) whatever the number of steps.

A trajectory that leaves the escape radius or becomes non-finite is frozen at its
last good state and flagged with its escape time; it can neither poison its
neighbours nor raise floating-point warnings. Frozen and finished trajectories, and
those an observer decides (decayed), leave the stepped batch (compaction), so they
cost nothing afterwards.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from pipeline.models.legacy import MODELS, Parameters, accelerations
from pipeline.engines.tableau import RK4, ButcherTableau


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

    def update(self, step: int, t: np.ndarray, y: np.ndarray, amplitude: np.ndarray | None = None) -> np.ndarray | None:
        """Called after step ``step`` (1-based) with the times ``t`` (N,) and states
        ``y`` (4, N), and max(|q1|, |q2|) of ``y`` when the caller has it (the
        integrator computes it for the escape test anyway), for the trajectories
        still being stepped (see ``leave``). May return a boolean mask of runs that
        are decided (decayed) and need not be stepped further, or None."""

    def leave(self, leaving: np.ndarray, from_step: int, frozen: np.ndarray) -> None:
        """The trajectories where ``leaving`` (bool over the lanes of the last update)
        is True stop being stepped; from step ``from_step`` to the batch's last step
        they would have stayed at ``frozen`` (4, K), which the observer must count as
        seen. Later updates cover only the others, in the same order."""

    def result(self) -> dict[str, np.ndarray]: ...


@dataclass(frozen=True)
class Outcome:
    """Final state (4, N), escape time (s, NaN where the run stayed inside), decay
    time (s, NaN unless an observer stopped the run as decayed: its state then) and
    the schedule that was run."""

    y: np.ndarray
    escape_time: np.ndarray
    schedule: Schedule
    decay_time: np.ndarray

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


#: 1/3 (rounded), the inverse of the mass matrix's M11 = 3.
ONE_THIRD = 1.0 / 3.0


def weight_groups(b: Sequence[float]) -> list[tuple[float, list[int]]]:
    """The final weights b_i grouped by value, groups in order of their first stage:
    y + sum_i b_i dt k_i is summed as y + sum_groups (b dt) sum_(i in group) k_i,
    one multiply per distinct weight (RK4: (k0 + k3) dt/6 + (k1 + k2) dt/3)."""
    groups: dict[float, list[int]] = {}
    for i, b_i in enumerate(b):
        if b_i:
            groups.setdefault(b_i, []).append(i)
    return list(groups.items())


def _is_one(k: np.ndarray | float) -> bool:
    return isinstance(k, float) and k == 1.0


#: A planned ufunc call: the ufunc and its operands, the output last.
Call = tuple[np.ufunc, tuple]


class _Stepper:
    """The lean form of ``rk_step``: every buffer allocated once per batch, every
    ufunc writing into one, so the step loop allocates nothing.

    It evaluates the same equations as ``pipeline.models.legacy.accelerations`` (the tests
    hold them equal to rounding), rearranged to share terms: with
    w = mu beta (v1 - v2) + c kappa d, r2 = s v1^2 + w and
    r1 = lam c f - s v2^2 - w - c q1 - mu v1; then a2 = (3 r2 - m12 r1) / det and
    a1 = (r1 - m12 a2) / 3. engine_numba repeats this operation order exactly.
    Coefficients that the whole batch shares are used as scalars (a product with
    exactly 1 is skipped).

    Stage i lives in ``stages[i]`` as rows (q1, q2, v1, v2, q1'', q2''), so its slope
    k_i is the contiguous view ``stages[i, 2:]`` (no copying of velocities); stage 0
    is the state itself, whose slope is (y[2:], stages[0, 4:]).

    A step is a fixed sequence of ~130 ufunc calls on fixed views: it is planned once
    per (y, out) pair of buffers (the integrator alternates two) and then replayed,
    which takes the Python work of slicing and dispatching out of the step loop.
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
        # (a_ij dt) per stage and term, and (b dt) per group of equal final weights.
        self.stage_weights = [[(j, a_ij * step) for j, a_ij in enumerate(row) if a_ij] for row in tableau.a]
        self.final_groups = [(b * step, members) for b, members in weight_groups(tableau.b)]
        self.stages = np.empty((tableau.stages, 6, n))
        self.scratch = np.empty((4, n))
        self.total = np.empty((4, n))
        self.work = np.empty((8, n))
        self._plans: list[tuple[np.ndarray, np.ndarray, list[Call]]] = []

    def _accelerations_plan(self, y: np.ndarray, out: np.ndarray) -> list[Call]:
        """The calls that put (q1'', q2'') of the states ``y`` into ``out`` (2, N)."""
        q1, q2, v1, v2 = y
        d, m12, s, f, w, r1, r2, tmp = self.work
        plan: list[Call] = [(np.subtract, (q1, q2, d))]
        if self.exact:
            plan += [(np.cos, (d, m12)), (np.sin, (d, s))]
            f = s
        else:  # m12 = 1 - d^2 / 2, s = d, f = d (1 - d^2 / 6)
            plan += [
                (np.square, (d, tmp)),
                (np.multiply, (tmp, -0.5, m12)),
                (np.add, (m12, 1.0, m12)),
                (np.multiply, (tmp, -1.0 / 6.0, f)),
                (np.add, (f, 1.0, f)),
                (np.multiply, (f, d, f)),
            ]
            s = d
        plan.append((np.subtract, (v1, v2, w)))
        if not _is_one(self.mu_beta):
            plan.append((np.multiply, (w, self.mu_beta, w)))
        plan += self._add_scaled(w, d, self.c_kappa, tmp, np.add)
        plan += [
            (np.square, (v1, r2)),
            (np.multiply, (r2, s, r2)),
            (np.add, (r2, w, r2)),
            (np.multiply, (f, self.lam_c, r1)),
            (np.square, (v2, tmp)),
            (np.multiply, (tmp, s, tmp)),
            (np.subtract, (r1, tmp, r1)),
            (np.subtract, (r1, w, r1)),
        ]
        plan += self._add_scaled(r1, q1, self.c, tmp, np.subtract)
        plan += self._add_scaled(r1, v1, self.mu, tmp, np.subtract)
        if self.gravity:
            g = np.sin if self.exact else np.positive
            plan += [
                (g, (q1, tmp)),
                (np.multiply, (tmp, self.gamma, tmp)),
                (np.multiply, (tmp, 3.0, tmp)),
                (np.add, (r1, tmp, r1)),
                (g, (q2, tmp)),
                (np.multiply, (tmp, self.gamma, tmp)),
                (np.add, (r2, tmp, r2)),
            ]
        # a2 = (3 r2 - m12 r1) / det with det = 3 - m12^2, then a1 from the first row
        # of M a = r: a1 = (r1 - m12 a2) / 3 (one division fewer; det >= 2).
        a1, a2 = out
        plan += [
            (np.square, (m12, tmp)),
            (np.subtract, (3.0, tmp, tmp)),
            (np.multiply, (m12, r1, a2)),
            (np.multiply, (r2, 3.0, r2)),
            (np.subtract, (r2, a2, a2)),
            (np.divide, (a2, tmp, a2)),
            (np.multiply, (m12, a2, a1)),
            (np.subtract, (r1, a1, a1)),
            (np.multiply, (a1, ONE_THIRD, a1)),
        ]
        return plan

    @staticmethod
    def _add_scaled(target, x, k, tmp, ufunc) -> list[Call]:
        """target = ufunc(target, x k), the product skipped when k is exactly 1."""
        if _is_one(k):
            return [(ufunc, (target, x, target))]
        return [(np.multiply, (x, k, tmp)), (ufunc, (target, tmp, target))]

    def _slope(self, y: np.ndarray, j: int) -> list[tuple[np.ndarray, slice]]:
        """k_j as (array, rows of out) pieces: one for j >= 1, two for the state's."""
        if j:
            return [(self.stages[j, 2:], slice(0, 4))]
        return [(y[2:], slice(0, 2)), (self.stages[0, 4:], slice(2, 4))]

    def _weighted(self, y: np.ndarray, j: int, weight, out: np.ndarray) -> list[Call]:
        """(weight k_j) into ``out`` (4, N)."""
        return [(np.multiply, (piece, weight, out[rows])) for piece, rows in self._slope(y, j)]

    def _sum(self, y: np.ndarray, i: int, j: int, out: np.ndarray) -> list[Call]:
        """k_i + k_j into ``out`` (i < j)."""
        if i:
            return [(np.add, (self.stages[i, 2:], self.stages[j, 2:], out))]
        return [(np.add, (piece, self.stages[j, 2:][rows], out[rows])) for piece, rows in self._slope(y, 0)]

    def _accumulate(self, y: np.ndarray, j: int, out: np.ndarray) -> list[Call]:
        """out += k_j."""
        return [(np.add, (out[rows], piece, out[rows])) for piece, rows in self._slope(y, j)]

    def _step_plan(self, y: np.ndarray, out: np.ndarray) -> list[Call]:
        stages, scratch, total = self.stages, self.scratch, self.total
        plan: list[Call] = []
        for i, terms in enumerate(self.stage_weights):
            source = y
            if terms:
                source = stages[i, :4]
                (j, weight), *rest = terms
                plan += self._weighted(y, j, weight, source)
                plan.append((np.add, (source, y, source)))
                for j, weight in rest:
                    plan += self._weighted(y, j, weight, scratch)
                    plan.append((np.add, (source, scratch, source)))
            plan += self._accelerations_plan(source, stages[i, 4:])
        # y + sum over groups of (b dt) (sum of the group's k_i), in group order.
        for g, (weight, (first, *others)) in enumerate(self.final_groups):
            group = total if g == 0 else scratch
            if others:
                second, *more = others
                plan += self._sum(y, first, second, group)
                for j in more:
                    plan += self._accumulate(y, j, group)
                plan.append((np.multiply, (group, weight, group)))
            else:
                plan += self._weighted(y, first, weight, group)
            if g:
                plan.append((np.add, (total, group, total)))
        plan.append((np.add, (total, y, out)))
        return plan

    def accelerations_into(self, y: np.ndarray, out: np.ndarray) -> None:
        """(q1'', q2'') of the states ``y`` into ``out`` (2, N)."""
        for ufunc, operands in self._accelerations_plan(y, out):
            ufunc(*operands)

    def step(self, y: np.ndarray, out: np.ndarray) -> None:
        """One step from ``y`` into ``out`` (both (4, N))."""
        plan = next(
            (plan for planned_y, planned_out, plan in self._plans if planned_y is y and planned_out is out), None
        )
        if plan is None:  # the plan holds views of these two buffers (kept alive with it)
            plan = self._step_plan(y, out)
            self._plans = [*self._plans[-1:], (y, out, plan)]
        for ufunc, operands in plan:
            ufunc(*operands)


class _ActiveLanes:
    """The trajectories still being stepped: their positions in the batch (``lanes``),
    step sizes, step counts and a ``_Stepper`` sized to them. ``keep`` returns the
    smaller set once some have left (compaction)."""

    def __init__(self, model_name: str, params: Parameters, schedule: Schedule, tableau: ButcherTableau, lanes):
        self.model_name, self.params, self.tableau = model_name, params, tableau
        self.lanes = lanes
        self.dt = schedule.dt
        self.n_steps = schedule.n_steps
        self.stepper = _Stepper(model_name, params, schedule.dt, tableau)
        m = lanes.size
        self.y_new = np.empty((4, m))
        self.amplitude, self.check, self.t = np.empty(m), np.empty(m), np.empty(m)
        #: The next step at which some of these runs end (they leave after it).
        self.next_end = int(self.n_steps.min()) if m else 0

    def keep(self, kept: np.ndarray) -> _ActiveLanes:
        schedule = Schedule(np.ascontiguousarray(self.dt[kept]), np.ascontiguousarray(self.n_steps[kept]))
        return _ActiveLanes(self.model_name, self.params.take(kept), schedule, self.tableau, self.lanes[kept])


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

    Runs that escaped, reached their last step or were decided by an observer
    (decayed, see ``observers.Envelope``) leave the stepped batch at once
    (compaction): later steps cost only the runs still going. Observers are told
    (``Observer.leave``) and account for the frozen state themselves.
    """
    if model_name not in MODELS:
        raise ValueError(f"unknown model {model_name!r}; allowed: {sorted(MODELS)}")
    final = np.array(y0, dtype=np.float64, order="C", copy=True)
    n = final.shape[1]
    schedule = schedule.for_batch(n)
    escape_time = np.full(n, np.nan)
    decay_time = np.full(n, np.nan)
    last_step = int(schedule.n_steps.max()) if n else 0
    active = _ActiveLanes(model_name, params, schedule, tableau, np.arange(n))
    y = final.copy()
    for observer in observers:
        observer.start(y, schedule)
    with np.errstate(all="ignore"):
        for step in range(1, last_step + 1):
            if not active.lanes.size:
                break
            y_new, amplitude = active.y_new, active.amplitude
            active.stepper.step(y, y_new)
            np.abs(y_new[0], out=amplitude)
            np.abs(y_new[1], out=active.check)
            np.maximum(amplitude, active.check, out=amplitude)
            # All inside at once: the largest amplitude (NaN if any is) within the
            # radius, and a finite sum of the velocities (non-finite if any is; an
            # overflowing sum of finite ones only sends us to the exact test).
            if not (amplitude.max() <= escape_radius and np.isfinite(y_new[2:].sum())):
                inside = amplitude <= escape_radius
                np.add(y_new[2], y_new[3], out=active.check)
                inside &= np.isfinite(active.check)
                if not inside.all():
                    left = ~inside
                    escape_time[active.lanes[left]] = active.dt[left] * step
                    # Frozen at the last state inside, which observers see from this step on.
                    frozen = y[:, left]
                    final[:, active.lanes[left]] = frozen
                    for observer in observers:
                        observer.leave(left, step, frozen)
                    y_new, amplitude = y_new[:, inside], amplitude[inside]
                    active = active.keep(inside)
                    if not active.lanes.size:
                        break
                    active.y_new[...], active.amplitude[...] = y_new, amplitude
                    y_new, amplitude = active.y_new, active.amplitude
                    y = np.empty_like(y_new)  # the spare buffer, sized to the runs left
            np.multiply(active.dt, step, out=active.t)
            decided = None
            for observer in observers:
                verdict = observer.update(step, active.t, y_new, amplitude)
                if verdict is not None:
                    decided = verdict if decided is None else decided | verdict
            # The new state becomes y; the old buffer takes the next step.
            active.y_new, y = y, y_new
            if step == last_step:
                break  # all stop here anyway
            if decided is not None:
                decay_time[active.lanes[decided]] = active.dt[decided] * step
            ended = active.n_steps == step if step == active.next_end else None
            if ended is not None or decided is not None:
                # Runs decided now, or at their last step, leave with this state.
                leaving = decided if ended is None else (ended if decided is None else ended | decided)
                final[:, active.lanes[leaving]] = y[:, leaving]
                for observer in observers:
                    observer.leave(leaving, step + 1, y[:, leaving])
                running = ~leaving
                y = np.ascontiguousarray(y[:, running])
                active = active.keep(running)
    final[:, active.lanes] = y
    return Outcome(y=final, escape_time=escape_time, schedule=schedule, decay_time=decay_time)
