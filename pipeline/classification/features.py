"""Features of a run from what the observers accumulated: trajectory -> feature vector.

The envelope (running maxima of max(|q1|, |q2|) in equal windows) is coarsened into
groups of at least ``GROUP_PERIODS`` of the longest oscillation period, so that a
group maximum is a faithful envelope sample even when two modes beat. The growth
rate is the least-squares slope of log(group maximum) against time over the settled
(trailing) part of the run.
"""

from __future__ import annotations

import numpy as np

#: Each envelope group spans at least this many of the longest period.
GROUP_PERIODS = 2.0


def group_sizes(window_length: np.ndarray, longest_period: np.ndarray, n_windows: int) -> np.ndarray:
    """Windows per envelope group (N,), at least one, at most ``n_windows``."""
    with np.errstate(invalid="ignore", divide="ignore"):
        size = np.ceil(GROUP_PERIODS * longest_period / window_length)
    size = np.where(np.isfinite(size), size, 1)
    return np.clip(size, 1, n_windows).astype(np.int64)


def fit_envelope(
    envelope: np.ndarray,
    window_length: np.ndarray,
    longest_period: np.ndarray,
    settle_fraction: float | np.ndarray,
    filled_windows: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Envelope features per trajectory from ``envelope`` (W, N) in rad.

    ``filled_windows`` (N,) limits each trajectory to its first windows (a run that
    escaped is frozen afterwards: its later windows carry no information); by
    default all W windows count. ``settle_fraction`` (the trailing share of the
    filled windows that is fitted) may differ per trajectory.

    Returns growth_rate (1/s, NaN when fewer than two groups fit in the settled part),
    envelope_groups (groups fitted), settled_duration (s, time spanned by them),
    initial_amplitude (rad, first window, which holds the initial state),
    settled_amplitude (rad, last group) and envelope_spread ((max - min) / max of
    the settled groups).
    """
    n_windows, n = envelope.shape
    sizes = group_sizes(window_length, longest_period, n_windows)
    filled = np.full(n, n_windows, dtype=np.int64) if filled_windows is None else np.asarray(filled_windows)
    settle = np.broadcast_to(np.asarray(settle_fraction, dtype=np.float64), (n,))
    # Per run: the windows of its settled part, and the whole groups that fit in them.
    settled_windows = filled - np.floor(filled * (1.0 - settle)).astype(np.int64)
    groups = settled_windows // sizes
    out = {
        "growth_rate": np.full(n, np.nan),
        "envelope_groups": groups,
        "settled_duration": groups * sizes * window_length,
        "initial_amplitude": envelope[0].copy(),
        "settled_amplitude": np.zeros(n),
        "envelope_spread": np.full(n, np.nan),
    }
    for size in np.unique(sizes):
        columns = np.flatnonzero(sizes == size)
        _fit_size(envelope, int(size), filled[columns], groups[columns], window_length[columns], columns, out)
    return out


def _fit_size(
    envelope: np.ndarray,
    size: int,
    filled: np.ndarray,
    groups: np.ndarray,
    window_length: np.ndarray,
    columns: np.ndarray,
    out: dict[str, np.ndarray],
) -> None:
    """Fit the trajectories ``columns`` that share a group size, each over its own
    last ``groups`` groups of ``size`` windows ending at its ``filled`` windows."""
    n_windows = envelope.shape[0]
    rows = max(int(groups.max()), 1)  # group rows, aligned on each run's last window
    span = rows * size
    if np.all(filled == n_windows):
        aligned = envelope[n_windows - span :, columns]
    else:
        window = filled[None, :] - span + np.arange(span)[:, None]
        aligned = np.where(window >= 0, envelope[np.maximum(window, 0), columns[None, :]], -np.inf)
    maxima = aligned.reshape(rows, size, columns.size).max(axis=1)
    out["settled_amplitude"][columns] = maxima[-1]  # the last group (or what there is of it)
    used = np.arange(rows)[:, None] >= rows - groups[None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        peak = np.where(used, maxima, -np.inf).max(axis=0)
        spread = (peak - np.where(used, maxima, np.inf).min(axis=0)) / peak
        out["envelope_spread"][columns] = np.where(groups >= 1, spread, np.nan)
        # Least squares of log(group maximum) against the group centres (in window
        # lengths, converted to 1/s), over each run's own groups.
        centred = np.where(used, size * (np.arange(rows)[:, None] - (rows - groups[None, :]) + 0.5), 0.0)
        centred -= np.where(used, size * groups[None, :] / 2.0, 0.0)
        log_peak = np.log(np.where(used, maxima, 1.0))
        mean = np.where(used, log_peak, 0.0).sum(axis=0) / np.maximum(groups, 1)
        slope = (centred * np.where(used, log_peak - mean, 0.0)).sum(axis=0) / (centred * centred).sum(axis=0)
    out["growth_rate"][columns] = np.where(groups >= 2, slope / window_length, np.nan)
