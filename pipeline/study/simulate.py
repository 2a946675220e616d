"""Run a batch of parameter points to labelled features: the kernel -> features ->
labels step, shared by a single ``simulate`` and every sweep chunk.

A run that is still undetermined at ``t_end`` (growth or decay too slow to tell) is
integrated again with twice the duration, up to ``t_max``. Then the damped runs a
periodic orbit can decide (limit cycles, undetermined runs, slow decays) shoot for
one from their final state (``pipeline.analysis.periodic``): a stable orbit makes a
certified limit cycle. Only what neither decides keeps the label ``undetermined``.
Every trajectory's numbers depend only on its own parameters, so a batch gives the
same result however it is cut into chunks.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.analysis.linear import eigenvalues, spectral_abscissa
from pipeline.analysis.periodic import CycleSettings, amplitude_columns, find_cycles
from pipeline.analysis.timestep import auto_step, longest_period, longest_swing
from pipeline.classification.classify import (
    Label,
    Thresholds,
    certification_candidates,
    certify,
    classify,
    unsettled_cycles,
)
from pipeline.classification.features import GROUP_PERIODS, fit_envelope
from pipeline.engines.observers import Recorder
from pipeline.engines.registry import get_engine, raw_features
from pipeline.engines.request import ObservationRequest
from pipeline.engines.schedule import Schedule
from pipeline.engines.windows import window_of
from pipeline.models import Model, Parameters
from pipeline.study.config import SolverConfig
from pipeline.study.cycle_status import COARSE, NOT_SHOT, TOO_LONG

#: Windows of the recorded envelope per run.
ENVELOPE_WINDOWS = 256
#: Trailing fraction of a run whose maxima are the reported amplitudes.
AMPLITUDE_TAIL = 0.1
#: A run stops as decayed once its envelope has stayed below the classifier's
#: decay_ratio x its start for this many of its longest linear periods: 1.5 x the
#: GROUP_PERIODS of an envelope group, so the settled group lies inside the quiet
#: stretch and the run is labelled stable exactly as if it had run to the end.
DECAY_HOLD_PERIODS = 1.5 * GROUP_PERIODS

#: Feature columns produced for every run besides the amplitudes (see README).
ENVELOPE_COLUMNS: tuple[str, ...] = (
    "growth_rate",
    "growth_rate_stderr",
    "late_growth_rate",
    "late_growth_rate_stderr",
    "period",
    "escape_time",
    "decay_time",
    "start_amplitude",
    "initial_amplitude",
    "settled_amplitude",
    "peak_amplitude",
    "envelope_spread",
    "envelope_groups",
    "settled_duration",
    "crossings",
    "turns",
    "final_speed",
)

#: Columns of the periodic orbit a run shot for (NaN / False / NOT_SHOT where it did not;
#: ``cycle_status``: ``pipeline.study.cycle_status``).
CYCLE_COLUMNS: tuple[str, ...] = ("certified", "cycle_status", "cycle_period", "cycle_amplitude", "floquet_max")


def feature_columns(model: Model) -> tuple[str, ...]:
    """The feature columns of a run of ``model``: the tail amplitude of each
    coordinate (rad), then ENVELOPE_COLUMNS and CYCLE_COLUMNS."""
    return tuple(f"amplitude_{name}" for name in model.coordinate_names) + ENVELOPE_COLUMNS + CYCLE_COLUMNS


def damping_measure(model: Model, params: Parameters) -> np.ndarray:
    """The sum of the model's damping parameters per run (0 exactly when undamped)."""
    total = np.zeros(len(params))
    for spec in model.parameters:
        if spec.damping:
            total = total + np.abs(getattr(params, spec.name))
    return total


def step_sizes(
    model: Model, params: Parameters, solver: SolverConfig, thresholds: Thresholds, s: np.ndarray | None = None
) -> np.ndarray:
    """The time step of every run (N,), s: the configured one, or ``auto_step``
    (``s``: the linear eigenvalues, if already computed)."""
    if solver.dt is None:
        return auto_step(model, params, thresholds.growth_tol, s)
    return np.full(len(params), float(solver.dt))


def _run_once(
    model: Model,
    params: Parameters,
    y0: np.ndarray,
    schedule: Schedule,
    solver: SolverConfig,
    thresholds: Thresholds,
    slow_period: np.ndarray,
) -> dict[str, np.ndarray]:
    """The features of one pass of every run. A run of fewer than ENVELOPE_WINDOWS
    steps records one window per step; runs are grouped by their window count, so
    that a run's numbers never depend on the other runs of its batch."""
    schedule = schedule.for_batch(len(params))
    windows = np.minimum(ENVELOPE_WINDOWS, schedule.n_steps)
    if np.all(windows == windows[0]):
        return _run_windows(model, params, y0, schedule, solver, thresholds, slow_period, int(windows[0]))
    features: dict[str, np.ndarray] = {}
    for count in np.unique(windows):
        group = np.flatnonzero(windows == count)
        part = _run_windows(
            model, params.take(group), y0[:, group], schedule.take(group), solver, thresholds, slow_period[group],
            int(count),
        )  # fmt: skip
        for name, values in part.items():
            if name not in features:
                features[name] = np.zeros((*values.shape[:-1], len(params)), dtype=values.dtype)
            features[name][..., group] = values
    return features


def _run_windows(
    model: Model,
    params: Parameters,
    y0: np.ndarray,
    schedule: Schedule,
    solver: SolverConfig,
    thresholds: Thresholds,
    slow_period: np.ndarray,
    n_windows: int,
) -> dict[str, np.ndarray]:
    window_length = schedule.t_end / n_windows
    hold = np.clip(np.ceil(DECAY_HOLD_PERIODS * slow_period / window_length), 1, n_windows).astype(np.int64)
    request = ObservationRequest(
        n_windows, AMPLITUDE_TAIL, thresholds.settle_fraction, solver.escape_radius, thresholds.decay_ratio, hold
    )
    observed = get_engine(solver.engine)(model, params, y0, schedule, request)
    features = {name: observed[name] for name in raw_features(model)}
    measured = np.where(np.isfinite(features["period"]), features["period"], 0.0)
    # A run that escaped or decayed is frozen: only the windows before carry information
    # (for a decayed run, the complete ones, all quiet at the end).
    escaped, decayed = np.isfinite(observed["escape_time"]), np.isfinite(observed["decay_time"])
    filled = np.full(len(params), n_windows, dtype=np.int64)
    with np.errstate(invalid="ignore"):
        filled[escaped] = np.ceil(observed["escape_time"][escaped] / window_length[escaped])
        decay_step = np.rint(observed["decay_time"][decayed] / schedule.dt[decayed]).astype(np.int64)
    filled[decayed] = window_of(decay_step, schedule.n_steps[decayed], n_windows)
    # The groups of a decayed run span the linear period (its tiny motion is linear),
    # so that the last one lies in the quiet windows (DECAY_HOLD_PERIODS); its decay
    # rate is fitted over its whole run, which may be short (it has no later part).
    period = np.where(decayed, slow_period, np.maximum(slow_period, measured))
    settle = np.where(decayed, 1.0, thresholds.settle_fraction)
    features.update(fit_envelope(observed["envelope"], window_length, period, settle, np.clip(filled, 1, n_windows)))
    features["start_amplitude"] = start_amplitude(y0, features["initial_amplitude"])
    dof = y0.shape[0] // 2
    features["final_speed"] = np.abs(observed["y"][dof:]).max(axis=0)
    features["final_state"] = observed["y"]
    return features


def start_amplitude(y0: np.ndarray, first_window: np.ndarray) -> np.ndarray:
    """max_i |q_i(0)| per run (rad), or the first envelope window's maximum where the
    run starts at q = 0 (with a velocity): the amplitude growth is measured from."""
    start = np.abs(y0[: y0.shape[0] // 2]).max(axis=0)
    return np.where(start > 0, start, first_window)


def run_batch(
    model: Model,
    params: Parameters,
    y0: np.ndarray,
    solver: SolverConfig,
    thresholds: Thresholds,
) -> dict[str, np.ndarray]:
    """Integrate, measure and classify every run of the batch, then check the step
    of the runs whose label could hang on it (``STEP_CHECK``).

    Returns columns of length n: ``feature_columns(model)``, ``label`` (str), ``t_end_used``
    (s), ``dt`` (s), ``step_checked`` (bool) and ``linear_abscissa`` (1/s, the spectral
    abscissa at q = 0 for reference; the label never uses it).
    """
    s = eigenvalues(model, params)  # once: the step, the slowest period and the abscissa use them
    dt = step_sizes(model, params, solver, thresholds, s)
    columns = _run_with_steps(model, params, y0, solver, thresholds, s, dt)
    columns["step_checked"] = np.zeros(len(params), dtype=bool)
    index = np.flatnonzero(step_sensitive(columns, solver) & (solver.max_steps * dt / 2.0 >= columns["t_end_used"]))
    factor = 2.0
    for _ in range(STEP_CHECK_HALVINGS):
        if not index.size:
            break
        finer = _run_with_steps(
            model,
            params.take(index),
            y0[:, index],
            solver,
            thresholds,
            s[index],
            dt[index] / factor,
            certify_cycles=False,
        )
        changed = finer["label"] != columns["label"][index]
        # Where the label moved with the step, the finer run is the better one.
        for name, values in finer.items():
            columns[name][index[changed]] = values[changed]
        columns["step_checked"][index] = True
        # Halve again where the label moved, or the finer run is still undetermined.
        unsure = changed | (finer["label"] == str(Label.UNDETERMINED))
        factor *= 2.0
        index = index[unsure & (solver.max_steps * dt[index] / factor >= finer["t_end_used"])]
    return columns


#: A label hangs on the step when the run escaped (the moment it left, through a
#: singular mass matrix or the radius, is where the auto step, chosen from the
#: linearisation at q = 0, is least sure), when it is a limit cycle no periodic
#: orbit certified, when it is still undetermined (a long, unsettled large motion:
#: at the auto step four lambda_q0_subcritical runs swinging at 1.2-2.4 rad for
#: 3200 s escape at dt / 2, dt / 4 and under DOP853), or when its motion came within
#: this fraction of the escape radius (a large-amplitude transient, far from the
#: linear regime the step is chosen for). Those runs are run again at half the step
#: (and again, see STEP_CHECK_HALVINGS); a label that changes takes the finer run's numbers.
STEP_CHECK_RADIUS_FRACTION = 0.5
#: Most halvings of the step check: a run whose label moved at dt / 2, or that is still
#: undetermined there, is run again at dt / 4 (and so on). At lam 2.28 of
#: basins_subcritical three runs held 1.6-1.7 rad at dt and dt / 2 that escape at
#: t = 750-770 s under DOP853.
STEP_CHECK_HALVINGS = 2


def step_sensitive(columns: dict[str, np.ndarray], solver: SolverConfig) -> np.ndarray:
    """The runs whose label could hang on the step (see STEP_CHECK_RADIUS_FRACTION)."""
    label = columns["label"]
    with np.errstate(invalid="ignore"):
        large = columns["peak_amplitude"] >= STEP_CHECK_RADIUS_FRACTION * solver.escape_radius
    uncertified = (label == str(Label.LIMIT_CYCLE)) & ~columns["certified"]
    undetermined = label == str(Label.UNDETERMINED)
    return np.isfinite(columns["escape_time"]) | uncertified | undetermined | large


def _run_with_steps(
    model: Model,
    params: Parameters,
    y0: np.ndarray,
    solver: SolverConfig,
    thresholds: Thresholds,
    s: np.ndarray,
    dt: np.ndarray,
    certify_cycles: bool = True,
) -> dict[str, np.ndarray]:
    """``run_batch`` at given steps dt (n,) s, without the step check (and, with
    ``certify_cycles`` False, without shooting: the step check compares labels, and
    a certified one is not rerun)."""
    n = len(params)
    slow_period = longest_period(model, params, s)
    swing = longest_swing(model, params, s)
    damping = damping_measure(model, params)
    names = feature_columns(model)[: -len(CYCLE_COLUMNS)]
    columns: dict[str, np.ndarray] = {}
    final_state = np.array(y0, dtype=np.float64, copy=True)
    labels = np.full(n, Label.UNDETERMINED, dtype=object)
    t_end_used = np.full(n, float(solver.t_end))
    abscissa = spectral_abscissa(model, params, s)
    longest = run_length_limit(solver, abscissa, dt)
    todo = np.arange(n)
    t_end = np.full(n, float(solver.t_end))
    while todo.size:
        sub = params.take(todo)
        schedule = Schedule.from_step(t_end[todo], dt[todo])
        features = _run_once(model, sub, y0[:, todo], schedule, solver, thresholds, slow_period[todo])
        for name in names:
            if name not in columns:
                columns[name] = np.zeros(n, dtype=features[name].dtype)
            columns[name][todo] = features[name]
        # What the rest rule needs besides the measurements: how long the run was and
        # the longest swing it had to see (classify's rule 6).
        timing = {"run_length": schedule.t_end, "swing_period": swing[todo]}
        labels[todo] = classify(features | timing, damping[todo], sub.c, thresholds)
        if solver.certify and not certify_cycles:
            # A step check's finer run is not shot: a cycle still growing is extended
            # like an undetermined run (unsettled_cycles; it may escape later).
            labels[todo] = unsettled_cycles(labels[todo], np.zeros(todo.size, dtype=bool), features, thresholds)
        final_state[:, todo] = features["final_state"]
        t_end_used[todo] = schedule.t_end
        todo = todo[(labels[todo] == Label.UNDETERMINED) & (t_end[todo] < longest[todo])]
        t_end[todo] = np.minimum(2.0 * t_end[todo], longest[todo])
    if certify_cycles and solver.certify:
        shot = (final_state, columns, labels, damping, slow_period, thresholds)
        labels = _certify(model, params, *shot, engine=solver.engine, step_budget=solver.max_steps)
    else:
        columns.update(_no_cycles(len(params)))
    if solver.certify:  # the step check's finer runs (not shot) too, so that they compare alike
        labels = unsettled_cycles(labels, columns["certified"], columns, thresholds)
    columns["label"] = np.array([str(label) for label in labels], dtype=object)
    columns["t_end_used"] = t_end_used
    columns["dt"] = np.array(dt, dtype=np.float64)
    columns["linear_abscissa"] = abscissa
    return columns


def run_length_limit(solver: SolverConfig, abscissa: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """How long (s) each undecided run may be extended: t_max, or (when the solver's
    ``growth_times`` is set) that many e-folding times 1 / |spectral abscissa| of its linearisation where that is longer
    (a slow growth or decay near a boundary needs its own time scale, not seconds),
    within ``max_steps`` steps of its dt. Runs whose rate is slower than
    growth_times / (max_steps dt) can stay undetermined: that is the band around a
    boundary the README states."""
    if solver.growth_times is None:
        return np.full(abscissa.shape, float(solver.t_max))
    with np.errstate(divide="ignore"):
        own = solver.growth_times / np.abs(abscissa)
    budget = solver.max_steps * dt
    return np.maximum(float(solver.t_max), np.minimum(np.where(np.isfinite(own), own, budget), budget))


def _no_cycles(n: int) -> dict[str, np.ndarray]:
    """CYCLE_COLUMNS for n runs that shot for no orbit."""
    return {
        "certified": np.zeros(n, dtype=bool),
        "cycle_status": np.full(n, NOT_SHOT, dtype=object),
        **{name: np.full(n, np.nan) for name in CYCLE_COLUMNS[2:]},
    }


def _certify(
    model: Model,
    params: Parameters,
    final_state: np.ndarray,
    columns: dict[str, np.ndarray],
    labels: np.ndarray,
    damping: np.ndarray,
    slow_period: np.ndarray,
    thresholds: Thresholds,
    engine: str = "numpy",
    step_budget: float | None = None,
) -> np.ndarray:
    """Shoot for a periodic orbit from the final state of every run a cycle can
    decide; fill CYCLE_COLUMNS and return the labels after ``certify``. ``engine``:
    the study's solver.engine, which also integrates the shooting's flows;
    ``step_budget``: CycleSettings.step_budget, the study's solver.max_steps (a run
    whose Newton needs more steps is not shot: it keeps its label, uncertified)."""
    columns.update(_no_cycles(len(params)))
    candidates = certification_candidates(labels, damping, columns)
    if not candidates.any():
        return labels
    index = np.flatnonzero(candidates)
    guess = np.where(np.isfinite(columns["period"][index]), columns["period"][index], slow_period[index])
    # Newton starts from every candidate's final state at once: a run labelled
    # limit_cycle or stable ended where it was going (on its orbit, or decaying onto
    # the equilibrium or onto a cycle), and an undetermined one has run to its longest
    # length, so it is as close to its attractor as the run's own step took it. An
    # undetermined run that did not converge so then integrates towards its attractor
    # (settling, with the secant step that speeds up a slow approach) and shoots again.
    settled = dataclasses.replace(SETTLED_CYCLES, step_budget=step_budget)
    cycles = _shoot(model, params, final_state, index, guess, np.ones(index.size, dtype=bool), settled, engine)
    retry = (labels[index] == Label.UNDETERMINED) & ~cycles["cycle_converged"] & ~cycles["too_long"]
    if retry.any():
        settling = CycleSettings(step_budget=step_budget)
        again = _shoot(model, params, final_state, index, guess, retry, settling, engine)
        for name, values in cycles.items():
            values[retry] = again[name][retry]
    labels, certified = certify(labels, cycles, candidates, thresholds)
    columns["certified"] = certified
    columns["cycle_status"][index] = cycles["cycle_status"]
    converged = cycles["cycle_converged"]
    amplitude = np.max([cycles[name] for name in amplitude_columns(model)], axis=0)
    columns["cycle_period"][index] = np.where(converged, cycles["cycle_period"], np.nan)
    columns["cycle_amplitude"][index] = np.where(converged, amplitude, np.nan)
    columns["floquet_max"][index] = np.where(converged, cycles["floquet_max"], np.nan)
    return labels


def _shoot(
    model: Model,
    params: Parameters,
    final_state: np.ndarray,
    index: np.ndarray,
    guess: np.ndarray,
    mask: np.ndarray,
    settings: CycleSettings,
    engine: str = "numpy",
) -> dict[str, np.ndarray]:
    """``find_cycles`` for the runs index[mask] from their final states and period
    guesses (guess (index.size,) s): the columns certification uses, of length
    index.size (False / NaN outside the mask)."""
    part = index[mask]
    found = find_cycles(model, params.take(part), final_state[:, part], guess[mask], settings=settings, engine=engine)
    cycles: dict[str, np.ndarray] = {}
    for name in ("cycle_converged", "cycle_period", "floquet_max", "floquet_trivial_error", *amplitude_columns(model)):
        values = found[name]
        cycles[name] = np.zeros(index.size, dtype=bool) if values.dtype == bool else np.full(index.size, np.nan)
        cycles[name][mask] = values
    cycles["cycle_status"] = np.full(index.size, NOT_SHOT, dtype=object)
    cycles["cycle_status"][mask] = np.where(found["refine_cut"], COARSE, found["cycle_status"])
    cycles["too_long"] = cycles["cycle_status"] == TOO_LONG
    return cycles


#: Shooting for runs already on their orbit, or decaying: Newton starts at once.
SETTLED_CYCLES = CycleSettings(settle_periods=0.0)


#: Most points a recorded trajectory keeps (the stride is chosen to stay below it).
RECORD_POINTS = 20_000


def record_trajectory(
    model: Model, params: Parameters, y0: np.ndarray, solver: SolverConfig, t_end: float, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """The decimated trajectory of ONE run: times (M,) s and states (M, 2N)."""
    schedule = Schedule.from_step(t_end, dt)
    recorder = Recorder(max(1, int(np.ceil(schedule.n_steps[0] / RECORD_POINTS))))
    request = ObservationRequest(1, AMPLITUDE_TAIL, 0.5, solver.escape_radius)
    get_engine("numpy")(model, params, y0, schedule, request, recorder)
    recorded = recorder.result()
    return recorded["t"][:, 0], recorded["y"][:, :, 0]
