"""Certified limit cycles: periodic orbits by shooting, and their Floquet multipliers.

A run that ends in a bounded, non-decaying oscillation is called a limit cycle only
when the periodic orbit is found and shown to attract: ``find_cycles`` solves, for
a batch of runs at once, the periodic-orbit equations

    phi_T(y0) - y0 = 0                    (2N equations: back where it started)
    (y0 - y_ref) . f(y_ref) = 0           (phase condition: fixes the point on the orbit)

for the unknowns y0 (2N: q in rad, v in rad/s) and the period T (s) by Newton's
method, the standard shooting formulation of AUTO / BifurcationKit, with y_ref the
start state and f the vector field ``model.derivative``. The flow phi_T is a
fixed-step classical RK4 of ``steps_per_period`` steps over T (each run its own
step T / M), and the monodromy matrix d phi_T / d y0 comes from central differences
of the flow: every run and its 2 * 2N perturbed copies are integrated together in
one batch. The derivative of phi_T in T is f(phi_T(y0)). The Newton matrix is

    [[ M - I,       f(phi_T(y0)) ],
     [ f(y_ref)^T,  0            ]].

What is solved is the periodic orbit of the RK4 map (the residual is evaluated
exactly; only the Newton matrix is approximate), so the period and amplitudes carry
the RK4 error, O((2 pi / M)^4) relative: 1e-10 to 2e-9 against DOP853 at M = 500 on
the two-bar column's cycles. M is doubled per run where the fastest linear mode needs
it (``max_step_rate``).

Before Newton the runs are integrated from y_start towards the attractor, in rounds
of ``settle_periods`` periods (``settle_steps`` RK4 steps per period) followed by
``measure_periods`` recorded ones, until the oscillation a (half the peak-to-peak
range of the q_i) grows or decays per period by less than ``settle_change`` times the
linear growth per period at y = 0, at most ``settle_rounds`` rounds. A slowly
creeping run (next to a Hopf point a run approaches its small cycle at a rate that
vanishes with lam - lam_cr) is sped up by a secant step on its growth per period as
a function of a^2 (linear in a^2 in Hopf's normal form), taken only in the direction
the run is moving (``_settle``). Each round measures the period from the upward
crossings of q1 through its mean and updates the guess: a period guess may be NaN,
then the first round starts from the period of the least stable oscillatory linear
mode at q = 0 (``model.jacobian``; 2 pi / |s| of the slowest mode if none
oscillates). With settle_periods = 0 and a period guess, Newton starts at y_start
itself (e.g. to follow an unstable cycle from a good guess).

Three safeguards make Newton reach the orbit from where a long run ended (each a
``CycleSettings`` field). The period guess is replaced by the first return of the
whole state (``_recurrence_period``): a q1 crossing may cut the period (q1 of the
5-link chain's large cycles crosses its mean three times per period, and Newton
from a third of it diverged: issue 13's uncertified chain cycles). A Newton step
that does not lower the relative residual by the Armijo factor is halved
(``_halvings``, checked at the next iteration's residual, so a good full step costs
nothing). And a converged orbit that does not return to within ``refine_tolerance``
under the RK4 map of twice the steps is solved again there (``_refine``; the exact
two-link chain with tip mass 10 needs 2000 steps per period for 1e-6).

At the solution the eigenvalues of the monodromy matrix are the Floquet
multipliers; one is the trivial 1 (its eigenvector along f). It is dropped (the one
closest to 1), ``floquet_max`` is the largest modulus of the rest, and a cycle is
``cycle_stable`` when it converged and floquet_max + floquet_trivial_error <
1 - stability_margin (the trivial multiplier's distance from 1 measures the
multipliers' error: the finite differences' and the RK4 map's). An orbit
whose oscillation (half the peak-to-peak range of every q_i) is below
``amplitude_floor`` is the equilibrium, not a cycle.

A run whose Newton would integrate each of its lanes (the run and its perturbed
copies) for more RK4 steps than ``CycleSettings.step_budget`` (an orbit of a very slow
mode beside a fast one: many steps per period) is not shot (``shooting_steps``; a
sweep's budget is the run's own solver.max_steps: a lane is integrated no longer
than a run may be). A converged orbit's refinement is bounded likewise, doubling by
doubling (``CycleSettings.refine_budget``, the same budget unless set): a doubling
beyond it is not taken, the orbit stays converged at its coarser accuracy and
``refine_cut`` says so.

``cycle_status`` says what happened to each run (``STATUSES``); every other column is
NaN where the run did not converge.

Every RK4 integration goes through ``_rk4``: in numpy (``engine='numpy'``, the
reference), or, with ``engine='numba'`` (or 'auto' where numba is installed), in the
compiled flow kernel of the model (``pipeline.engines.numba_flow``: the model's
generated lane code, each run its own step, the recorded path of the runs that need
one). Everything measured from the path (oscillation, period, first return, Hermite
peaks) stays here, the same code for both; the two engines agree to rounding
(fused multiply-adds), so a certified cycle's period, amplitudes and multipliers
agree to the shooting's tolerances.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType

import numpy as np

from pipeline.analysis.shooting_status import STATUSES  # noqa: F401  (the search's outcomes, re-exported)
from pipeline.models import Model, Parameters


@dataclass(frozen=True)
class CycleSettings:
    """Settings of ``find_cycles`` (units in each line)."""

    #: RK4 steps per period of the shooting flow (each run its own step T / steps_per_period, s).
    steps_per_period: int = 500
    #: Periods integrated per settling round before the measured ones (0 with a period
    #: guess: no settling, Newton starts at y_start).
    settle_periods: float = 5.0
    #: RK4 steps per period while settling and measuring the period.
    settle_steps: int = 100
    #: Periods recorded at the end of each settling round to measure the period and the
    #: change of the oscillation (at least 2).
    measure_periods: int = 3
    #: Settled when the growth of the oscillation per period (|ln ratio|) is below this
    #: fraction of the linear growth per period at y = 0 (|max Re s| T; near a Hopf
    #: point both vanish together), dimensionless.
    settle_change: float = 1e-2
    #: ... or below this absolute growth per period (dimensionless).
    settle_floor: float = 1e-7
    #: Largest number of settling rounds (Newton starts after them, settled or not).
    settle_rounds: int = 10
    #: Growth of the oscillation per period (|ln ratio|) below which a run still settling
    #: is sped up by the amplitude secant (see ``_settle``; 0: never).
    extrapolate_below: float = 0.1
    #: Largest change of the oscillation amplitude by one secant step (factor, > 1).
    extrapolation_factor: float = 2.0
    #: Largest |s| h of any RK4 step, s the eigenvalues of the Jacobian at y = 0 (RK4 is
    #: stable to 2.8 on the real axis): more steps per period where the fastest mode needs them.
    max_step_rate: float = 0.5
    #: Convergence: max |phi_T(y0) - y0| over the state, relative to the orbit size
    #: (largest half peak-to-peak range of any state component), dimensionless.
    tolerance: float = 1e-9
    #: Newton steps before giving up (cycle_converged False).
    max_iterations: int = 15
    #: Newton gives up early when the residual has not reached a new low for this many steps.
    stall_iterations: int = 4
    #: A converged cycle is stable when floquet_max < 1 - stability_margin (dimensionless;
    #: the multipliers carry ~1e-9 from the differences and the RK4 map, and next to a
    #: Hopf point 1 - floquet_max ~ 2 T d(Re s)/d lam (lam - lam_cr) is small).
    stability_margin: float = 1e-6
    #: Oscillation (half the peak-to-peak range of every q_i over the orbit, rad) below
    #: which the orbit is the equilibrium, not a cycle.
    amplitude_floor: float = 1e-6
    #: Central-difference step of the monodromy along state component j, relative to
    #: that component's half peak-to-peak range over the orbit (rad or rad/s; at
    #: least 1e-3 of the orbit size).
    fd_step: float = 1e-5
    #: Largest Newton change of T per step, relative to T (the step is scaled down to it).
    max_period_step: float = 0.25
    #: Largest Newton change of y0 per step, relative to the orbit size (scaled down to it).
    max_state_step: float = 0.5
    #: T must stay within [T_guess / period_range, T_guess * period_range] (T_guess after
    #: settling), else the run fails (dimensionless, > 1).
    period_range: float = 3.0
    #: The period guess is replaced by the first return of the whole state: the first
    #: local minimum of |y(t) - y0| / (orbit size) below ``recurrence_tolerance`` past
    #: half the guess, searched over this many guessed periods (0: keep the guess). A
    #: q1 crossing can miss the period: on the 5-link chain's large cycles q1 crosses its
    #: mean three times per period, and Newton started from a third of it diverged.
    recurrence_periods: int = 4
    #: RK4 steps per guessed period of that search.
    recurrence_steps: int = 100
    #: Largest relative distance of a return (dimensionless).
    recurrence_tolerance: float = 0.05
    #: Backtracking line search on the residual: a Newton step (after the caps above)
    #: is halved up to this many times until the relative residual at the trial point
    #: falls below (1 - armijo x fraction of the step taken) x the current one (0: plain
    #: Newton). Without it Newton diverged on the exact chain's large cycles.
    line_search_halvings: int = 8
    #: Sufficient-decrease constant of the line search (dimensionless, in (0, 1)).
    armijo: float = 1e-4
    #: A converged orbit's point must come back to within this fraction of the orbit
    #: size (max_i cycle_amplitude_q_i) under the RK4 map of twice the steps, else it
    #: is solved again there, up to ``refinements`` doublings (dimensionless; the RK4
    #: map's orbit error). The exact chain's large cycles need it: at 500 steps the
    #: N = 2 cycle at lam 2.20 was 4e-3 rad and 1.5e-4 in T off DOP853, at 4000 1e-7.
    refine_tolerance: float = 1e-6
    #: Most doublings of steps_per_period for ``refine_tolerance``.
    refinements: int = 3
    #: Most RK4 steps the Newton iteration of one run may integrate each of its lanes
    #: (the run and its 2 * 2N perturbed copies, integrated side by side): its
    #: max_iterations + 1 flows over one period at the run's step count
    #: (``shooting_steps``); a run beyond it is not shot (status 'too_long'), checked at
    #: the period guess, after settling and after the first-return search. None: no
    #: bound. A sweep sets it to the run's own solver.max_steps: a lane is integrated no
    #: longer than the run itself may be, so certifying costs at most about 2 * 2N + 1
    #: runs' budgets (Newton's T may grow within period_range, whose step count then
    #: doubles, up to 4x that; settling and the first return add a few per cent). An orbit
    #: of a very slow mode beside a fast one (a 5-link chain under a tip mass 1e6: T =
    #: 39,000 s, |s| = 5.6 1/s, 512,000 steps per period, 8.2e6 per lane) would otherwise
    #: take minutes per run. A converged orbit's refinement (``_refine``) has its own
    #: bound, ``refine_budget``.
    step_budget: float | None = None
    #: Most RK4 steps per lane a converged orbit's refinement may integrate at one
    #: doubling (its check flow, one period at the doubled steps_per_period, and its
    #: Newton there, ``shooting_steps``); None: step_budget's (no bound when that is
    #: None too; math.inf: never bounded). Without it the refinement of an orbit whose
    #: Newton just fitted step_budget could cost up to 2 + 4 + 8 = 14 times that Newton
    #: (``refinements`` 3). A doubling beyond it is not taken: the orbit stays converged
    #: and certified at the accuracy of the step count it was last solved at, marked
    #: by ``refine_cut``. The shipped studies' largest Newton is 32,000 steps per lane,
    #: 8 x that (the third doubling) is below their budget (solver.max_steps 2e6): no
    #: shipped refinement is cut.
    refine_budget: float | None = None

    def refine_limit(self) -> float:
        """The refinement's bound in RK4 steps per lane (``refine_budget``; inf: none)."""
        bound = self.step_budget if self.refine_budget is None else self.refine_budget
        return math.inf if bound is None else float(bound)

    def __post_init__(self):
        positive = (
            "steps_per_period",
            "settle_steps",
            "settle_change",
            "settle_rounds",
            "tolerance",
            "max_iterations",
            "stall_iterations",
            "fd_step",
            "max_period_step",
            "max_state_step",
            "max_step_rate",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"CycleSettings.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("settle_periods", "stability_margin", "amplitude_floor"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"CycleSettings.{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("step_budget", "refine_budget"):
            if getattr(self, name) is not None and not getattr(self, name) > 0:
                raise ValueError(f"CycleSettings.{name} must be > 0 or None, got {getattr(self, name)!r}")
        if not self.measure_periods >= 2:
            raise ValueError(f"CycleSettings.measure_periods must be >= 2, got {self.measure_periods!r}")
        if not self.extrapolation_factor > 1:
            raise ValueError(f"CycleSettings.extrapolation_factor must be > 1, got {self.extrapolation_factor!r}")
        if not self.extrapolate_below >= 0:
            raise ValueError(f"CycleSettings.extrapolate_below must be >= 0, got {self.extrapolate_below!r}")
        if not self.period_range > 1:
            raise ValueError(f"CycleSettings.period_range must be > 1, got {self.period_range!r}")
        if not (self.recurrence_periods >= 0 and self.recurrence_steps > 0 and self.recurrence_tolerance > 0):
            raise ValueError("CycleSettings.recurrence_periods must be >= 0, recurrence_steps and _tolerance > 0")
        if not self.line_search_halvings >= 0:
            raise ValueError(f"CycleSettings.line_search_halvings must be >= 0, got {self.line_search_halvings!r}")
        if not self.refine_tolerance > 0:
            raise ValueError(f"CycleSettings.refine_tolerance must be > 0, got {self.refine_tolerance!r}")
        if not self.refinements >= 0:
            raise ValueError(f"CycleSettings.refinements must be >= 0, got {self.refinements!r}")
        if not 0 < self.armijo < 1:
            raise ValueError(f"CycleSettings.armijo must lie in (0, 1), got {self.armijo!r}")


#: Engines ``find_cycles`` integrates with: the numpy RK4 (``_rk4``) or the compiled
#: flow (``pipeline.engines.numba_flow``); 'auto' is numba when it can be imported.
ENGINES: tuple[str, ...] = ("auto", "numpy", "numba")

# ------------------------------------------------------------------ integration


class Field:
    """The vector field y -> dy/dt (D, m) of the runs ``params`` (a callable), and, with
    ``flow`` (a ``numba_flow.flow_module``), their compiled RK4 flow (``_rk4`` uses it).
    The numpy kernel's constants and the compiled kernel's parameter rows are made on
    first use."""

    def __init__(self, model: Model, params: Parameters, flow: ModuleType | None = None):
        self.model, self.params, self.flow = model, params, flow

    @functools.cached_property
    def constants(self) -> tuple:
        return self.model.constants(self.params)

    @functools.cached_property
    def parameter_rows(self) -> np.ndarray:
        from pipeline.engines.numba_flow import parameter_rows

        return parameter_rows(self.model, self.params)

    def __call__(self, y: np.ndarray) -> np.ndarray:
        dof = self.model.n_dof
        return np.concatenate([y[dof:], self.model.accelerations(self.params, y, self.constants)])


def _field(model: Model, params: Parameters, flow: ModuleType | None = None) -> Field:
    """The vector field (and with ``flow`` the compiled flow) of the runs ``params``."""
    return Field(model, params, flow)


def _flow_module(model: Model, engine: str) -> ModuleType | None:
    """The compiled flow module of ``model`` where ``engine`` resolves to numba, else None."""
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; allowed: {ENGINES}")
    from pipeline.engines.registry import resolve_engine

    if resolve_engine(engine) != "numba":
        return None
    try:
        from pipeline.engines.numba_flow import flow_module
    except ImportError:  # numba not installed
        if engine == "numba":
            raise RuntimeError("engine 'numba' needs the numba package: pip install numba") from None
        return None
    return flow_module(model)


def _rk4(
    field: Callable[[np.ndarray], np.ndarray],
    y: np.ndarray,
    h: np.ndarray,
    steps: int,
    record: int = 0,
    record_lanes: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(y after ``steps`` RK4 steps of h (m,) s from y (D, m), the states of the first
    ``record_lanes`` runs (all by default) at the last ``record`` + 1 step points
    (record + 1, D, record_lanes); empty when record = 0). A ``Field`` with a compiled
    flow integrates in it (``numba_flow.rk4``, the same steps to rounding), any other
    field here in numpy."""
    flow = getattr(field, "flow", None)
    if flow is not None:
        from pipeline.engines.numba_flow import rk4

        return rk4(flow, field.parameter_rows, y, h, steps, record, record_lanes)
    lanes = y.shape[1] if record_lanes is None else min(record_lanes, y.shape[1])
    path = np.empty((record + 1, y.shape[0], lanes)) if record else np.empty((0, y.shape[0], lanes))
    first = steps - record
    if record and first == 0:
        path[0] = y[:, :lanes]
    half, sixth = 0.5 * h, h / 6.0
    for k in range(steps):
        k1 = field(y)
        k2 = field(y + half * k1)
        k3 = field(y + half * k2)
        k4 = field(y + h * k3)
        y = y + sixth * (k1 + 2.0 * (k2 + k3) + k4)
        if record and k + 1 >= first:
            path[k + 1 - first] = y[:, :lanes]
    return y, path


def _hermite_peaks(q: np.ndarray, v: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(max, min) over time (..., m) of the cubic Hermite interpolant through the step
    points q (S + 1, ..., m) rad with slopes q' = v rad/s and steps h (m,) s."""
    q0, q1 = q[:-1], q[1:]
    m0, m1 = v[:-1] * h, v[1:] * h
    b = m0
    c = -3.0 * q0 - 2.0 * m0 + 3.0 * q1 - m1
    d = 2.0 * q0 + m0 - 2.0 * q1 + m1
    high, low = q.max(axis=0), q.min(axis=0)
    # p(s) = q0 + b s + c s^2 + d s^3; p'(s) = b + 2 c s + 3 d s^2 = 0 on (0, 1).
    a2, a1, a0 = 3.0 * d, 2.0 * c, b
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = a1 * a1 - 4.0 * a2 * a0
        root = np.sqrt(np.where(disc >= 0, disc, np.nan))
        qq = -0.5 * (a1 + np.copysign(root, a1))
        candidates = (qq / a2, a0 / qq, np.where(a2 == 0, -a0 / a1, np.nan))
        for s in candidates:
            inside = (s > 0) & (s < 1)
            s = np.where(inside, s, 0.0)
            p = q0 + s * (b + s * (c + s * d))
            high = np.maximum(high, np.where(inside, p, -np.inf).max(axis=0))
            low = np.minimum(low, np.where(inside, p, np.inf).min(axis=0))
    return high, low


def _least_stable_period(s: np.ndarray) -> np.ndarray:
    """A first period guess (n,) s: 2 pi / |Im s| of the oscillatory eigenvalue of the
    Jacobian at y = 0 with the largest real part; where no eigenvalue oscillates (the
    equilibrium diverges, the motion may still saturate into a cycle), 2 pi / |s| of the
    slowest nonzero eigenvalue (NaN if there is none). ``s`` (n, 2N) 1/s: the runs'
    eigenvalues (``_spectrum``)."""
    rows = np.arange(len(s))
    oscillating = np.abs(s.imag) > 1e-9 * np.abs(s)
    omega = np.abs(s.imag[rows, np.argmax(np.where(oscillating, s.real, -np.inf), axis=1)])
    slowest = np.where(np.abs(s) > 0, np.abs(s), np.inf).min(axis=1)
    with np.errstate(divide="ignore"):
        return np.where(
            oscillating.any(axis=1), 2.0 * np.pi / omega, 2.0 * np.pi / np.where(slowest < np.inf, slowest, np.nan)
        )


def _spectrum(model: Model, params: Parameters) -> np.ndarray:
    """The eigenvalues (n, 2N) of the Jacobian at y = 0, 1/s (LAPACK, matrix by
    matrix: a run's row does not depend on the batch it is in, so the rows of a
    subset are those of the whole, bit for bit, and are taken, not recomputed)."""
    return np.linalg.eigvals(model.jacobian(params))


def _ordered_mean(x: np.ndarray) -> np.ndarray:
    """The mean over axis 0, summed in order (cumsum never pairs terms), so that a
    run's numbers do not depend on how many runs share its batch (numpy's mean uses
    pairwise summation when the reduced axis happens to be the inner one)."""
    return np.cumsum(x, axis=0)[-1] / x.shape[0]


def _crossing_period(q1: np.ndarray, h: np.ndarray) -> np.ndarray:
    """The mean interval (m,) s between upward crossings of q1 (S + 1, m) rad through its
    mean, the samples h (m,) s apart (linear interpolation; NaN below 2 crossings)."""
    q = q1 - _ordered_mean(q1)
    up = (q[:-1] < 0) & (q[1:] >= 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        times = np.arange(up.shape[0])[:, None] + q[:-1] / (q[:-1] - q[1:])
    first = np.where(up, times, np.inf).min(axis=0)
    last = np.where(up, times, -np.inf).max(axis=0)
    count = up.sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(count >= 2, (last - first) / (count - 1) * h, np.nan)


def _steps(period: np.ndarray, fastest: np.ndarray, minimum: int, rate: float) -> np.ndarray:
    """RK4 steps per period (m,) int: ``minimum`` times the smallest power of 2 that makes
    |s| h <= rate for the run's fastest linear rate |s| (fastest (m,), 1/s). Per run, so
    that a run's answer does not depend on the batch it is in; powers of 2, so that a
    batch splits into few groups of equal step count."""
    with np.errstate(invalid="ignore", divide="ignore"):
        doublings = np.ceil(np.log2(period * fastest / (rate * minimum)))
    doublings = np.clip(np.where(np.isfinite(doublings), doublings, 0), 0, 30)
    return (minimum * 2**doublings).astype(int)


def shooting_steps(period: np.ndarray, fastest: np.ndarray, settings: CycleSettings) -> np.ndarray:
    """RK4 steps (m,) that the Newton iteration of runs of period ``period`` (m,) s and
    fastest linear rate ``fastest`` (m,) 1/s integrates each of its lanes (the run and
    its perturbed copies, side by side) at most: max_iterations + 1 flows over one
    period at the run's step count (``_steps``)."""
    counts = _steps(period, fastest, settings.steps_per_period, settings.max_step_rate)
    return (settings.max_iterations + 1) * counts.astype(float)


def _groups(steps: np.ndarray):
    """(step count, positions) for each distinct step count of a batch."""
    for count in np.unique(steps):
        yield int(count), np.flatnonzero(steps == count)


def _oscillation(path: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Half the peak-to-peak range (m,) rad of the most oscillating q_i over a recorded
    stretch path (S + 1, D, m) (cubic Hermite between the steps h (m,) s)."""
    dof = path.shape[1] // 2
    high, low = _hermite_peaks(path[:, :dof], path[:, dof:], h)
    return 0.5 * (high - low).max(axis=0)


def _settle(
    field_of: Callable[[np.ndarray], Field],
    y: np.ndarray,
    period: np.ndarray,
    fastest: np.ndarray,
    linear_rate: np.ndarray,
    settings: CycleSettings,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Integrate the runs towards their attractor (see the module docstring);
    ``field_of(positions)`` is the vector field of those runs.

    Each round records ``measure_periods`` periods and measures the growth of the
    oscillation a (rad) per period, g = ln(a_last / a_first) / (measure_periods - 1). A
    run is settled when |g| < settle_change |sigma0| T (sigma0 = linear_rate (m,) 1/s, the
    largest Re s at y = 0) or |g| < settle_floor. A slow run (|g| < extrapolate_below)
    is sped up by a secant step on g(a^2) = 0 through this round's and the previous
    round's (a^2, g), Hopf's normal form (g = T (sigma - c a^2)) being linear in a^2:
    its state is scaled about its mean to the predicted amplitude (by a factor within
    [1 / extrapolation_factor, extrapolation_factor]), only in the direction the run
    is moving (up where it grows, down where it decays), so that a decaying run is
    never pushed towards a cycle that does not attract it.

    A run whose equilibrium is stable (sigma0 < 0) and whose oscillation decays at the
    linear rate (|g - sigma0 T| < settle_change |sigma0| T) is in the equilibrium's
    basin: it is done, and marked decaying.

    Returns (y (D, m) at the end, period (m,) s measured (NaN if not), oscillation
    (m,) rad of the last period, half_range (D, m) of every state component over the
    last period, decaying (m,) bool)."""
    dim, m = y.shape
    measured = np.full(m, np.nan)
    oscillation = np.full(m, np.nan)
    half_range = np.full((dim, m), np.nan)
    previous_a2 = np.full(m, np.nan)
    previous_g = np.full(m, np.nan)
    decaying = np.zeros(m, dtype=bool)
    period = period.copy()
    open_ = np.arange(m)
    for _ in range(settings.settle_rounds):
        finished = np.zeros(m, dtype=bool)
        counts = _steps(period[open_], fastest[open_], settings.settle_steps, settings.max_step_rate)
        for steps, where in _groups(counts):
            runs = open_[where]
            record = settings.measure_periods * steps
            total = int(math.ceil(settings.settle_periods * steps)) + record
            h = period[runs] / steps
            end, path = _rk4(field_of(runs), y[:, runs], h, total, record)
            last = path[-steps - 1 :]
            half_range[:, runs] = 0.5 * (last.max(axis=0) - last.min(axis=0))
            osc = _oscillation(last, h)
            oscillation[runs] = osc
            with np.errstate(invalid="ignore", divide="ignore"):
                growth = np.log(osc / _oscillation(path[: steps + 1], h)) / (settings.measure_periods - 1)
            new = _crossing_period(path[:, 0], h)
            measured[runs] = new
            period[runs] = np.where(np.isfinite(new), new, period[runs])
            linear = linear_rate[runs] * period[runs]  # linear growth per period at y = 0
            settled = np.abs(growth) < np.maximum(settings.settle_change * np.abs(linear), settings.settle_floor)
            decaying[runs] = (linear < 0) & (np.abs(growth - linear) < settings.settle_change * np.abs(linear))
            finished[runs] = (
                ~np.isfinite(end).all(axis=0)
                | ~np.isfinite(growth)
                | settled
                | decaying[runs]
                | (osc < settings.amplitude_floor)
            )
            # Secant on g(a^2) for the slow runs still open.
            a2 = osc * osc
            with np.errstate(invalid="ignore", divide="ignore"):
                target = a2 - growth * (a2 - previous_a2[runs]) / (growth - previous_g[runs])
                factor = np.sqrt(target / a2)
            use = (
                ~finished[runs]
                & (np.abs(growth) < settings.extrapolate_below)
                & (target > 0)
                & np.isfinite(factor)
                & (np.sign(factor - 1.0) == np.sign(growth))
            )
            factor = np.clip(
                np.where(use, factor, 1.0), 1.0 / settings.extrapolation_factor, settings.extrapolation_factor
            )
            centre = _ordered_mean(last)
            y[:, runs] = centre + factor * (end - centre)
            previous_a2[runs], previous_g[runs] = a2, growth
        open_ = open_[~finished[open_]]
        if not open_.size:
            break
    return y, measured, oscillation, half_range, decaying


def _flow_and_monodromy(
    field: Field, y0: np.ndarray, period: np.ndarray, delta: np.ndarray, steps: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(phi_T(y0) (D, n), monodromy (n, D, D), half peak-to-peak range (D, n) of every
    state component over the orbit, max |q_i| (N, n) rad over the orbit from the cubic
    Hermite interpolant): the runs and their 2D perturbed copies (y0 +- delta_j e_j,
    delta (D, n)) in one RK4 batch of ``steps`` steps; ``field`` is the vector field of
    the runs tiled 2D + 1 times."""
    dim, n = y0.shape
    dof = dim // 2
    lanes = 2 * dim + 1
    start = np.tile(y0, (1, lanes))
    for j in range(dim):
        start[j, (1 + j) * n : (2 + j) * n] += delta[j]
        start[j, (1 + dim + j) * n : (2 + dim + j) * n] -= delta[j]
    h = period / steps
    end, path = _rk4(field, start, np.tile(h, lanes), steps, steps, record_lanes=n)  # the runs' own path
    end = end.reshape(dim, lanes, n)
    monodromy = (end[:, 1 : 1 + dim] - end[:, 1 + dim :]) / (2.0 * delta[None, :, :])  # [i, j, run]
    half_range = 0.5 * (path.max(axis=0) - path.min(axis=0))
    high, low = _hermite_peaks(path[:, :dof], path[:, dof:], h)
    return end[:, 0], np.moveaxis(monodromy, 2, 0), half_range, np.maximum(np.abs(high), np.abs(low))


def _flow(
    field_of: Callable[[np.ndarray], Field],
    y0: np.ndarray,
    period: np.ndarray,
    fastest: np.ndarray,
    settings: CycleSettings,
) -> np.ndarray:
    """phi_T(y0) (D, m) of the shooting flow: RK4 over T = period (m,) s in the run's own
    step count (``_steps``, as in the Newton iteration), grouped by step count;
    ``field_of(positions)`` is the vector field of those of the m runs."""
    out = np.empty_like(y0)
    counts = _steps(period, fastest, settings.steps_per_period, settings.max_step_rate)
    for steps, where in _groups(counts):
        out[:, where] = _rk4(field_of(where), y0[:, where], period[where] / steps, steps)[0]
    return out


def _recurrence_period(
    field_of: Callable[[np.ndarray], Field],
    y: np.ndarray,
    period: np.ndarray,
    fastest: np.ndarray,
    settings: CycleSettings,
) -> np.ndarray:
    """The first return time (m,) s of each run from y (D, m): integrate
    ``recurrence_periods`` guessed periods (``recurrence_steps`` RK4 steps each) and take
    the first local minimum past half the guess of d(t)^2 = sum_j ((y_j(t) - y_j(0)) / s)^2
    (s the orbit size, the largest half peak-to-peak range over the stretch) with
    d < ``recurrence_tolerance``, refined by a parabola through the three samples about
    it; the guess itself where there is none."""
    out = period.copy()
    counts = _steps(period, fastest, settings.recurrence_steps, settings.max_step_rate)
    for steps, where in _groups(counts):
        total = settings.recurrence_periods * steps
        h = period[where] / steps
        _, path = _rk4(field_of(where), y[:, where], h, total, total)
        size = 0.5 * (path.max(axis=0) - path.min(axis=0)).max(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            d2 = np.cumsum(((path - y[None, :, where]) / size) ** 2, axis=1)[:, -1]  # (total + 1, m)
            inner = d2[1:-1]
            minimum = (inner <= d2[:-2]) & (inner < d2[2:]) & (inner < settings.recurrence_tolerance**2)
        minimum[: max(steps // 2 - 1, 0)] = False
        found = minimum.any(axis=0)
        k = np.argmax(minimum, axis=0) + 1
        columns = np.arange(where.size)
        before, at, after = d2[k - 1, columns], d2[k, columns], d2[k + 1, columns]
        with np.errstate(invalid="ignore", divide="ignore"):
            curvature = before - 2.0 * at + after
            shift = np.where(curvature > 0, 0.5 * (before - after) / curvature, 0.0)
        returned = (k + np.clip(shift, -0.5, 0.5)) * h
        out[where] = np.where(found & np.isfinite(returned), returned, period[where])
    return out


def _halvings(
    flow: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    y0: np.ndarray,
    period: np.ndarray,
    step: np.ndarray,
    scale: np.ndarray,
    residual: np.ndarray,
    size: np.ndarray,
    settings: CycleSettings,
) -> np.ndarray:
    """Backtracking for the runs whose Newton step ``scale`` * step from (y0, T = period)
    did not decrease the residual enough: the largest of scale / 2, scale / 4, ...
    (``line_search_halvings`` of them, all integrated at once in one batch) at which the
    relative residual max |phi_T(y) - y| / size at (y0 + a step[:D], T + a step[D]) is
    below (1 - armijo a) x ``residual`` (the one at y0, relative to the same ``size``);
    the smallest where none is (its residual then stalls and the stall test ends it).
    ``flow(positions, y, T)`` is phi_T for those runs (positions repeat)."""
    dim, m = y0.shape
    halvings = settings.line_search_halvings
    factors = 0.5 ** np.arange(1, halvings + 1)  # (H,)
    where = np.tile(np.arange(m), halvings)  # halving-major: lane k m + j is run j at factors[k]
    a = np.repeat(factors, m) * scale[where]
    y = y0[:, where] + a * step[:dim, where]
    t = period[where] + a * step[dim, where]
    with np.errstate(invalid="ignore", divide="ignore"):
        trial = np.abs(flow(where, y, t) - y).max(axis=0) / size[where]
        ok = (trial <= (1.0 - settings.armijo * a) * residual[where]).reshape(halvings, m)
    first = np.where(ok.any(axis=0), np.argmax(ok, axis=0), halvings - 1)
    return scale * factors[first]


def _floquet(monodromy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(floquet_max (n,), |trivial - 1| (n,)): the largest multiplier modulus but the
    trivial one (the multiplier closest to 1), and that one's distance from 1."""
    mult = np.linalg.eigvals(monodromy)
    distance = np.abs(mult - 1.0)
    trivial = np.argmin(distance, axis=1)
    rows = np.arange(len(mult))
    modulus = np.abs(mult)
    modulus[rows, trivial] = -np.inf
    return modulus.max(axis=1), distance[rows, trivial]


def _solve(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solutions (n, K) of the systems matrix (n, K, K) x = rhs (n, K), NaN where singular."""
    try:
        return np.linalg.solve(matrix, rhs[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:
        out = np.full(rhs.shape, np.nan)
        for i in range(len(rhs)):
            try:
                out[i] = np.linalg.solve(matrix[i], rhs[i])
            except np.linalg.LinAlgError:
                pass
        return out


# ------------------------------------------------------------------ shooting


def amplitude_columns(model: Model) -> tuple[str, ...]:
    """The names of ``find_cycles``' per-coordinate orbit amplitudes (rad) for ``model``."""
    return tuple(f"cycle_amplitude_{q}" for q in model.coordinate_names)


def find_cycles(
    model: Model,
    params: Parameters,
    y_start: np.ndarray,
    period_guess: np.ndarray,
    *,
    settings: CycleSettings = CycleSettings(),
    engine: str = "numpy",
) -> dict[str, np.ndarray]:
    """Periodic orbits by batched Newton shooting near the states y_start (see the module
    docstring).

    model         the model (``constants``, ``accelerations``, ``jacobian``, ``n_dof``)
    params        the runs' Parameters, length n
    y_start       (2N, n) start states (q rad, v rad/s), e.g. the final states of runs
    period_guess  (n,) s, e.g. from zero crossings of q1; NaN: measured here
    engine        'numpy' (the RK4 flow in numpy), 'numba' (compiled, ``numba_flow``;
                  the same results to rounding) or 'auto' (numba when installed)

    Returns columns (n,): cycle_status (str, ``STATUSES``), cycle_converged (bool),
    cycle_period (s), cycle_amplitude_q1..qN (rad, max |q_i| over the orbit, from the
    cubic Hermite interpolant of the RK4 steps), cycle_start_q1..vN (the orbit's point
    y0 on the phase plane: q rad, v rad/s), floquet_max, floquet_trivial_error
    (|trivial multiplier - 1|, a check of the solution), cycle_stable (bool),
    cycle_residual (relative, see ``CycleSettings.tolerance``), iterations (Newton
    steps taken), refine_cut (bool: a converged orbit whose refinement stopped at
    ``CycleSettings.refine_budget``, kept at its coarser accuracy). Floats are NaN
    where the run did not converge (cycle_residual and iterations are kept where
    Newton ran, cycle_residual NaN where it did not).
    """
    y_start = np.asarray(y_start, dtype=float)
    dim = 2 * model.n_dof
    if y_start.shape != (dim, len(params)):
        raise ValueError(f"y_start must have shape {(dim, len(params))} (2N, n), got {y_start.shape}")
    flow = _flow_module(model, engine)
    # Runs that escape end non-finite and are marked failed: their arithmetic is not an error.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _find_cycles(model, params, y_start, period_guess, settings, flow)


def _find_cycles(
    model: Model,
    params: Parameters,
    y_start: np.ndarray,
    period_guess: np.ndarray,
    settings: CycleSettings,
    flow: ModuleType | None = None,
    spectrum: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """``find_cycles`` on checked input (``flow``: the compiled flow module, or None for
    numpy; ``spectrum``: the runs' ``_spectrum`` when the caller has it)."""
    n, dof = len(params), model.n_dof
    dim = 2 * dof
    guess = np.array(np.broadcast_to(np.asarray(period_guess, dtype=float), (n,)))
    guess[~(guess > 0)] = np.nan
    status = np.full(n, "not_converged", dtype=object)
    period_out = np.full(n, np.nan)
    residual_out = np.full(n, np.nan)
    iterations = np.zeros(n, dtype=int)
    floquet_max = np.full(n, np.nan)
    trivial = np.full(n, np.nan)
    amplitude = np.full((dof, n), np.nan)
    orbit_start = np.full((dim, n), np.nan)

    def field_of(index: np.ndarray, lanes: int = 1) -> Field:
        return _field(model, params.take(np.tile(index, lanes)), flow)

    spectrum = _spectrum(model, params) if spectrum is None else spectrum  # once: every guess and bound below
    fastest = np.abs(spectrum).max(axis=1)  # 1/s
    linear_rate = spectrum.real.max(axis=1)  # 1/s

    # Settle (and measure the period) where asked or where no guess was given.
    y_ref = y_start.copy()
    period = guess.copy()
    half_range = np.abs(y_start)
    finite = np.isfinite(y_start).all(axis=0)
    unknown = np.isnan(guess) & finite
    first_guess = guess
    if settings.step_budget is not None and unknown.any():
        first_guess = np.where(unknown, _least_stable_period(spectrum), guess)
    within = _within_budget(first_guess, fastest, settings)
    status[finite & ~within] = "too_long"
    settle = np.flatnonzero(finite & within & (unknown | (settings.settle_periods > 0)))
    if settle.size:
        start_period = np.where(unknown[settle], _least_stable_period(spectrum[settle]), guess[settle])
        ok = np.isfinite(start_period)
        settle = settle[ok]
        state, measured, oscillation, ranges, decaying = _settle(
            lambda index: field_of(settle[index]),
            y_start[:, settle].copy(),
            start_period[ok],
            fastest[settle],
            linear_rate[settle],
            settings,
        )
        period[settle] = np.where(np.isfinite(measured), measured, period[settle])
        half_range[:, settle] = ranges
        if settings.settle_periods > 0:
            y_ref[:, settle] = state
        status[settle[decaying]] = "decaying"
        status[settle[oscillation < settings.amplitude_floor]] = "equilibrium"
        status[settle[~np.isfinite(state).all(axis=0)]] = "failed"
    status[np.isnan(period) & (status == "not_converged")] = "no_period"
    status[~finite] = "failed"
    status[(status == "not_converged") & ~_within_budget(period, fastest, settings)] = "too_long"
    active = np.flatnonzero(status == "not_converged")
    f_ref = np.full_like(y_ref, np.nan)
    if active.size:
        f_ref[:, active] = field_of(active)(y_ref[:, active])
    bad = ~np.isfinite(f_ref[:, active]).all(axis=0)
    status[active[bad]] = "failed"
    active = active[~bad]
    if active.size and settings.recurrence_periods:
        period[active] = _recurrence_period(
            lambda index: field_of(active[index]), y_ref[:, active], period[active], fastest[active], settings
        )
    if active.size and settings.step_budget is not None:  # the first return may be a longer period
        costly = ~_within_budget(period[active], fastest[active], settings)
        status[active[costly]] = "too_long"
        active = active[~costly]
    centre = period.copy()  # the range T must stay in is about the settled guess

    y0 = y_ref.copy()
    tiny = np.finfo(float).tiny
    best = np.full(n, np.inf)  # lowest residual so far, and when
    best_iteration = np.zeros(n, dtype=int)
    # The last Newton step of each run (taken from prev_y0, prev_period: step fraction
    # prev_scale of prev_step, residual prev_residual relative to prev_size there); a
    # pending step is checked for sufficient decrease at the next iteration's residual,
    # so that a good full step costs no extra integration (backtracking: ``_halvings``).
    pending = np.zeros(n, dtype=bool)
    prev_y0, prev_step = np.zeros((dim, n)), np.zeros((dim + 1, n))
    prev_period, prev_scale, prev_residual, prev_size = np.zeros(n), np.zeros(n), np.full(n, np.inf), np.ones(n)
    for iteration in range(settings.max_iterations + 1):
        if not active.size:
            break
        counts = _steps(period[active], fastest[active], settings.steps_per_period, settings.max_step_rate)
        phi = np.empty((dim, active.size))
        monodromy = np.empty((active.size, dim, dim))
        ranges = np.empty((dim, active.size))
        peaks = np.empty((dof, active.size))
        for steps, where in _groups(counts):
            runs = active[where]
            previous = half_range[:, runs]
            delta = settings.fd_step * np.maximum(previous, 1e-3 * previous.max(axis=0) + tiny)
            phi[:, where], monodromy[where], ranges[:, where], peaks[:, where] = _flow_and_monodromy(
                field_of(runs, 2 * dim + 1), y0[:, runs], period[runs], delta, steps
            )
        half_range[:, active] = ranges
        size = ranges.max(axis=0)
        oscillation = ranges[:dof].max(axis=0)
        mismatch = phi - y0[:, active]
        with np.errstate(invalid="ignore", divide="ignore"):
            residual = np.abs(mismatch).max(axis=0) / size
        residual_out[active] = residual
        iterations[active] = iteration
        lower = residual < best[active]
        best[active[lower]] = residual[lower]
        best_iteration[active[lower]] = iteration
        stalled = iteration - best_iteration[active] >= settings.stall_iterations

        ok = np.isfinite(residual) & np.isfinite(monodromy).all(axis=(1, 2))
        flat = ok & (oscillation < settings.amplitude_floor)
        done = ok & ~flat & (residual < settings.tolerance)
        status[active[~ok]] = "failed"
        status[active[flat]] = "equilibrium"
        if done.any():
            idx = active[done]
            status[idx] = "converged"
            period_out[idx] = period[idx]
            orbit_start[:, idx] = y0[:, idx]
            floquet_max[idx], trivial[idx] = _floquet(monodromy[done])
            amplitude[:, idx] = peaks[:, done]
        open_ = ok & ~flat & ~done & ~stalled
        back = np.zeros(active.size, dtype=bool)
        if settings.line_search_halvings:
            with np.errstate(invalid="ignore"):
                enough = residual <= (1.0 - settings.armijo * prev_scale[active]) * prev_residual[active]
            back = open_ & pending[active] & ~enough
        pending[active] = False
        if iteration == settings.max_iterations or not open_.any():
            break

        # Backtrack the runs whose last step did not decrease the residual enough: they
        # move to a shorter step from where it was taken and are evaluated again next time.
        retreat = active[back]
        if retreat.size:

            def trial_flow(where: np.ndarray, y: np.ndarray, t: np.ndarray, runs: np.ndarray = retreat) -> np.ndarray:
                lanes = runs[where]
                return _flow(lambda sub: field_of(lanes[sub]), y, t, fastest[lanes], settings)

            fraction = _halvings(
                trial_flow,
                prev_y0[:, retreat],
                prev_period[retreat],
                prev_step[:, retreat],
                prev_scale[retreat],
                prev_residual[retreat],
                prev_size[retreat],
                settings,
            )
            y0[:, retreat] = prev_y0[:, retreat] + fraction * prev_step[:dim, retreat]
            period[retreat] = prev_period[retreat] + fraction * prev_step[dim, retreat]
        open_ &= ~back

        # Newton step on (y0, T) for the runs still open.
        idx = active[open_]
        jac = np.zeros((idx.size, dim + 1, dim + 1))
        jac[:, :dim, :dim] = monodromy[open_] - np.eye(dim)
        jac[:, :dim, dim] = field_of(idx)(phi[:, open_]).T
        jac[:, dim, :dim] = f_ref[:, idx].T
        phase = np.cumsum((y0[:, idx] - y_ref[:, idx]) * f_ref[:, idx], axis=0)[-1]
        rhs = np.concatenate([-mismatch[:, open_], -phase[None]]).T
        step = _solve(jac, rhs).T
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.minimum(1.0, settings.max_period_step * period[idx] / np.maximum(np.abs(step[dim]), tiny))
            scale = np.minimum(
                scale, settings.max_state_step * size[open_] / np.maximum(np.abs(step[:dim]).max(axis=0), tiny)
            )
        scale = np.where(np.isfinite(step).all(axis=0), scale, 0.0)
        prev_y0[:, idx], prev_period[idx], prev_step[:, idx] = y0[:, idx], period[idx], step
        prev_scale[idx], prev_residual[idx], prev_size[idx] = scale, residual[open_], size[open_]
        pending[idx] = True
        y0[:, idx] += scale * step[:dim]
        period[idx] += scale * step[dim]
        inside = (period[idx] > centre[idx] / settings.period_range) & (
            period[idx] < centre[idx] * settings.period_range
        )
        good = np.isfinite(step).all(axis=0) & inside
        status[idx[~good]] = "failed"
        active = np.sort(np.concatenate([idx[good], retreat]))

    converged = status == "converged"
    result: dict[str, np.ndarray] = {
        "cycle_status": status.astype(str),
        "cycle_converged": converged,
        "cycle_period": period_out,
    }
    for i, name in enumerate(amplitude_columns(model)):
        result[name] = amplitude[i]
    for i, name in enumerate(model.state_names):
        result[f"cycle_start_{name}"] = orbit_start[i]
    result["floquet_max"] = floquet_max
    result["floquet_trivial_error"] = trivial
    result["cycle_residual"] = residual_out
    result["iterations"] = iterations
    result["refine_cut"] = np.zeros(n, dtype=bool)
    if settings.refinements:
        _refine(model, params, result, settings, flow, spectrum)
    # The multipliers carry the RK4 map's error, of which the trivial one's distance
    # from 1 is the measure: a cycle is stable only beyond it.
    with np.errstate(invalid="ignore"):
        bound = result["floquet_max"] + result["floquet_trivial_error"]
        result["cycle_stable"] = result["cycle_converged"] & (bound < 1.0 - settings.stability_margin)
    return result


def _within_budget(period: np.ndarray, fastest: np.ndarray, settings: CycleSettings) -> np.ndarray:
    """(m,) bool: the runs whose Newton fits ``settings.step_budget`` (all of them when it
    is None; a NaN period fits: it is not shot for another reason)."""
    if settings.step_budget is None:
        return np.ones(period.shape, dtype=bool)
    return ~(shooting_steps(period, fastest, settings) > settings.step_budget)


def _refine(
    model: Model,
    params: Parameters,
    result: dict[str, np.ndarray],
    settings: CycleSettings,
    flow: ModuleType | None = None,
    spectrum: np.ndarray | None = None,
) -> None:
    """Check every converged orbit against the RK4 map of twice the steps per period:
    where its point does not come back to within ``refine_tolerance`` of the orbit size
    (max_i cycle_amplitude_q_i) under the finer map, solve it again there, from its
    point and period; up to ``refinements`` doublings. A refined orbit replaces the
    coarse one in ``result``; one whose refinement fails stays (coarse, and flagged in
    no column: the check is about accuracy, not existence).

    A doubling whose check flow or Newton would integrate a lane for more RK4 steps
    than ``settings.refine_limit()`` is not taken: the orbit stays converged (and so
    certifiable) at the accuracy of the last step count it was solved at, and
    ``refine_cut`` is True for it. ``spectrum``: the runs' ``_spectrum``."""
    spectrum = _spectrum(model, params) if spectrum is None else spectrum
    fastest_all = np.abs(spectrum).max(axis=1)  # 1/s
    limit = settings.refine_limit()
    todo = np.flatnonzero(result["cycle_converged"])
    finer = settings
    names = amplitude_columns(model)
    for _ in range(settings.refinements):
        if not todo.size:
            return
        finer = dataclasses.replace(  # bounded by refine_limit (below), not by step_budget again
            finer, steps_per_period=2 * finer.steps_per_period, settle_periods=0.0, refinements=0, step_budget=None
        )
        period, fastest = result["cycle_period"][todo], fastest_all[todo]
        counts = _steps(period, fastest, finer.steps_per_period, finer.max_step_rate).astype(float)
        cut = counts > limit  # not even checked at the finer map
        result["refine_cut"][todo[cut]] = True
        todo = todo[~cut]
        if not todo.size:
            return
        start = np.array([result[f"cycle_start_{name}"][todo] for name in model.state_names])
        period = result["cycle_period"][todo]
        size = np.max([result[name][todo] for name in names], axis=0)
        sub = params.take(todo)

        def field(where: np.ndarray, sub: Parameters = sub) -> Field:
            return _field(model, sub.take(where), flow)

        end = _flow(field, start, period, fastest_all[todo], finer)
        error = np.abs(end - start).max(axis=0) / size
        keep = ~(error <= settings.refine_tolerance)
        todo, start, period = todo[keep], start[:, keep], period[keep]
        costly = shooting_steps(period, fastest_all[todo], finer) > limit  # its Newton at the finer map
        result["refine_cut"][todo[costly]] = True
        todo, start, period = todo[~costly], start[:, ~costly], period[~costly]
        if not todo.size:
            return
        again = _find_cycles(model, params.take(todo), start, period, finer, flow, spectrum[todo])
        ok = again["cycle_converged"]
        for name, values in result.items():
            if name in again and name != "refine_cut":
                values[todo[ok]] = again[name][ok]
        todo = todo[ok]
