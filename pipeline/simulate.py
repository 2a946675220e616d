"""Run a batch of parameter points to labelled features: the kernel -> features ->
labels step, shared by a single ``simulate`` and every sweep chunk.

A run that is still undetermined at ``t_end`` (growth or decay too slow to tell) is
integrated again with twice the duration, up to ``t_max``; only then does it keep
the label ``undetermined``. Every trajectory's numbers depend only on its own
parameters, so a batch gives the same result however it is cut into chunks.
"""

from __future__ import annotations

import numpy as np

from pipeline.classify import Label, Thresholds, classify
from pipeline.config import SolverConfig
from pipeline.engines import RAW_FEATURES, ObservationRequest, get_engine
from pipeline.features import fit_envelope
from pipeline.integrate import Schedule
from pipeline.linear import eigenvalues, spectral_abscissa
from pipeline.model import Parameters
from pipeline.observers import Recorder
from pipeline.timestep import auto_step, longest_period

#: Windows of the recorded envelope per run.
ENVELOPE_WINDOWS = 256
#: Trailing fraction of a run whose maxima are the reported amplitudes.
AMPLITUDE_TAIL = 0.1

#: Feature columns produced for every run, with units (see README).
FEATURE_COLUMNS: tuple[str, ...] = (
    "amplitude_q1",
    "amplitude_q2",
    "growth_rate",
    "period",
    "escape_time",
    "initial_amplitude",
    "settled_amplitude",
    "envelope_spread",
    "envelope_groups",
    "settled_duration",
    "crossings",
)


def step_sizes(
    params: Parameters, solver: SolverConfig, thresholds: Thresholds, s: np.ndarray | None = None
) -> np.ndarray:
    """The time step of every run (N,), s: the configured one, or ``auto_step``
    (``s``: the linear eigenvalues, if already computed)."""
    if solver.dt is None:
        return auto_step(params, thresholds.growth_tol, s)
    return np.full(len(params), float(solver.dt))


def _run_once(
    params: Parameters,
    y0: np.ndarray,
    schedule: Schedule,
    solver: SolverConfig,
    thresholds: Thresholds,
    slow_period: np.ndarray,
) -> dict[str, np.ndarray]:
    n_windows = int(min(ENVELOPE_WINDOWS, schedule.n_steps.min()))
    request = ObservationRequest(n_windows, AMPLITUDE_TAIL, thresholds.settle_fraction, solver.escape_radius)
    observed = get_engine(solver.engine)(solver.model, params, y0, schedule, request)
    features = {name: observed[name] for name in RAW_FEATURES}
    measured = np.where(np.isfinite(features["period"]), features["period"], 0.0)
    window_length = schedule.t_end / n_windows
    # An escaped run is frozen: only the windows up to its escape carry information.
    escaped = np.isfinite(observed["escape_time"])
    with np.errstate(invalid="ignore"):
        filled = np.where(escaped, np.ceil(observed["escape_time"] / window_length), n_windows)
    features.update(
        fit_envelope(
            observed["envelope"],
            window_length,
            np.maximum(slow_period, measured),
            thresholds.settle_fraction,
            np.clip(filled, 1, n_windows).astype(np.int64),
        )
    )
    return features


def run_batch(
    params: Parameters,
    y0: np.ndarray,
    solver: SolverConfig,
    thresholds: Thresholds,
) -> dict[str, np.ndarray]:
    """Integrate, measure and classify every run of the batch.

    Returns columns of length N: the FEATURE_COLUMNS, ``label`` (str), ``t_end_used``
    (s), ``dt`` (s) and ``linear_abscissa`` (1/s, the spectral abscissa at q = 0 for
    reference; the label never uses it).
    """
    n = len(params)
    s = eigenvalues(params)  # once: the step, the slowest period and the abscissa use them
    dt = step_sizes(params, solver, thresholds, s)
    slow_period = longest_period(params, s)
    columns: dict[str, np.ndarray] = {}
    labels = np.full(n, Label.UNDETERMINED, dtype=object)
    t_end_used = np.full(n, float(solver.t_end))
    todo = np.arange(n)
    t_end = solver.t_end
    while todo.size:
        sub = params.take(todo)
        schedule = Schedule.from_step(t_end, dt[todo])
        features = _run_once(sub, y0[:, todo], schedule, solver, thresholds, slow_period[todo])
        for name in FEATURE_COLUMNS:
            if name not in columns:
                columns[name] = np.zeros(n, dtype=features[name].dtype)
            columns[name][todo] = features[name]
        labels[todo] = classify(features, sub.mu, sub.c, thresholds)
        t_end_used[todo] = schedule.t_end
        if t_end >= solver.t_max:
            break
        todo = todo[labels[todo] == Label.UNDETERMINED]
        t_end = min(2.0 * t_end, solver.t_max)
    columns["label"] = np.array([str(label) for label in labels], dtype=object)
    columns["t_end_used"] = t_end_used
    columns["dt"] = dt
    columns["linear_abscissa"] = spectral_abscissa(params, s)
    return columns


#: Most points a recorded trajectory keeps (the stride is chosen to stay below it).
RECORD_POINTS = 20_000


def record_trajectory(
    params: Parameters, y0: np.ndarray, solver: SolverConfig, t_end: float, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """The decimated trajectory of ONE run: times (M,) s and states (M, 4)."""
    schedule = Schedule.from_step(t_end, dt)
    recorder = Recorder(max(1, int(np.ceil(schedule.n_steps[0] / RECORD_POINTS))))
    request = ObservationRequest(1, AMPLITUDE_TAIL, 0.5, solver.escape_radius)
    get_engine("numpy")(solver.model, params, y0, schedule, request, recorder)
    recorded = recorder.result()
    return recorded["t"][:, 0], recorded["y"][:, :, 0]
