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
    filled = np.full(n, n_windows, dtype=np.int64) if filled_windows is None else filled_windows
    out = {
        "growth_rate": np.full(n, np.nan),
        "envelope_groups": np.zeros(n, dtype=np.int64),
        "settled_duration": np.zeros(n),
        "initial_amplitude": envelope[0].copy(),
        "settled_amplitude": np.zeros(n),
        "envelope_spread": np.full(n, np.nan),
    }
    settle = np.broadcast_to(np.asarray(settle_fraction, dtype=np.float64), (n,))
    fractions, settle_code = np.unique(settle, return_inverse=True)
    keys = np.stack([sizes, filled, settle_code.reshape(-1)])
    for size, end, code in np.unique(keys, axis=1).T:
        columns = np.flatnonzero((sizes == size) & (filled == end) & (settle_code.reshape(-1) == code))
        _fit_block(envelope[:end, columns], int(size), float(fractions[code]), window_length[columns], columns, out)
    return out


def _fit_block(
    block: np.ndarray,
    size: int,
    settle_fraction: float,
    window_length: np.ndarray,
    columns: np.ndarray,
    out: dict[str, np.ndarray],
) -> None:
    """Fit the trajectories ``columns`` that share a group size and a filled length."""
    n_windows = block.shape[0]
    settled_windows = n_windows - int(np.floor(n_windows * (1.0 - settle_fraction)))
    groups = settled_windows // size
    if groups == 0:
        out["settled_amplitude"][columns] = block[-size:].max(axis=0)
        return
    used = block[n_windows - groups * size :].reshape(groups, size, columns.size).max(axis=1)
    out["settled_amplitude"][columns] = used[-1]
    out["envelope_groups"][columns] = groups
    out["settled_duration"][columns] = groups * size * window_length
    peak = used.max(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out["envelope_spread"][columns] = (peak - used.min(axis=0)) / peak
    if groups < 2:
        return
    # Group centres in units of the window length; the slope is converted to 1/s.
    centres = size * (np.arange(groups) + 0.5)
    centred = centres - centres.mean()
    with np.errstate(divide="ignore", invalid="ignore"):
        log_peak = np.log(used)
        slope = (centred @ (log_peak - log_peak.mean(axis=0))) / (centred @ centred)
    out["growth_rate"][columns] = slope / window_length
