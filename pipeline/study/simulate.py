"""Run a batch of parameter points to labelled features: the kernel -> features ->
labels step, shared by a single ``simulate`` and every sweep chunk.

A run that is still undetermined at ``t_end`` (growth or decay too slow to tell) is
integrated again with twice the duration, up to ``t_max``; only then does it keep
the label ``undetermined``. Every trajectory's numbers depend only on its own
parameters, so a batch gives the same result however it is cut into chunks.
"""

from __future__ import annotations

import numpy as np

from pipeline.analysis.linear import eigenvalues, spectral_abscissa
from pipeline.analysis.timestep import auto_step, longest_period
from pipeline.classification.classify import Label, Thresholds, classify
from pipeline.classification.features import GROUP_PERIODS, fit_envelope
from pipeline.engines.observers import Recorder
from pipeline.engines.registry import get_engine, raw_features
from pipeline.engines.request import ObservationRequest
from pipeline.engines.schedule import Schedule
from pipeline.engines.windows import window_of
from pipeline.models import Model, Parameters
from pipeline.study.config import SolverConfig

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
    "period",
    "escape_time",
    "decay_time",
    "initial_amplitude",
    "settled_amplitude",
    "envelope_spread",
    "envelope_groups",
    "settled_duration",
    "crossings",
)


def feature_columns(model: Model) -> tuple[str, ...]:
    """The feature columns of a run of ``model``: the tail amplitude of each
    coordinate (rad), then ENVELOPE_COLUMNS."""
    return tuple(f"amplitude_{name}" for name in model.coordinate_names) + ENVELOPE_COLUMNS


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
    n_windows = int(min(ENVELOPE_WINDOWS, schedule.n_steps.min()))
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
    return features


def run_batch(
    model: Model,
    params: Parameters,
    y0: np.ndarray,
    solver: SolverConfig,
    thresholds: Thresholds,
) -> dict[str, np.ndarray]:
    """Integrate, measure and classify every run of the batch.

    Returns columns of length n: ``feature_columns(model)``, ``label`` (str), ``t_end_used``
    (s), ``dt`` (s) and ``linear_abscissa`` (1/s, the spectral abscissa at q = 0 for
    reference; the label never uses it).
    """
    n = len(params)
    s = eigenvalues(model, params)  # once: the step, the slowest period and the abscissa use them
    dt = step_sizes(model, params, solver, thresholds, s)
    slow_period = longest_period(model, params, s)
    damping = damping_measure(model, params)
    names = feature_columns(model)
    columns: dict[str, np.ndarray] = {}
    labels = np.full(n, Label.UNDETERMINED, dtype=object)
    t_end_used = np.full(n, float(solver.t_end))
    todo = np.arange(n)
    t_end = solver.t_end
    while todo.size:
        sub = params.take(todo)
        schedule = Schedule.from_step(t_end, dt[todo])
        features = _run_once(model, sub, y0[:, todo], schedule, solver, thresholds, slow_period[todo])
        for name in names:
            if name not in columns:
                columns[name] = np.zeros(n, dtype=features[name].dtype)
            columns[name][todo] = features[name]
        labels[todo] = classify(features, damping[todo], sub.c, thresholds)
        t_end_used[todo] = schedule.t_end
        if t_end >= solver.t_max:
            break
        todo = todo[labels[todo] == Label.UNDETERMINED]
        t_end = min(2.0 * t_end, solver.t_max)
    columns["label"] = np.array([str(label) for label in labels], dtype=object)
    columns["t_end_used"] = t_end_used
    columns["dt"] = dt
    columns["linear_abscissa"] = spectral_abscissa(model, params, s)
    return columns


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
