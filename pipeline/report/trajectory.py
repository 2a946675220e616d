"""One run's trajectory as a table and as the paper's Figure 2/3 layout.

The figure has four panels: q1, q2 against t; q1', q2' against t; and the phase
planes q1-q1' and q2-q2'. It is returned, never saved or shown (headless).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

TRAJECTORY_COLUMNS = ("t", "q1", "q2", "v1", "v2")


def trajectory_frame(t: np.ndarray, y: np.ndarray) -> pd.DataFrame:
    """Columns t (s), q1, q2 (rad), v1, v2 (rad/s) from times (M,) and states (M, 4)."""
    return pd.DataFrame({"t": t, "q1": y[:, 0], "q2": y[:, 1], "v1": y[:, 2], "v2": y[:, 3]})


def trajectory_figure(frame: pd.DataFrame, title: str) -> Figure:
    """The paper's layout: displacements, rates, and the two phase planes."""
    fig = Figure(figsize=(11, 8), layout="constrained")
    (ax_q, ax_v), (ax_p1, ax_p2) = fig.subplots(2, 2)
    ax_q.plot(frame["t"], frame["q1"], label="q₁", lw=0.8)
    ax_q.plot(frame["t"], frame["q2"], label="q₂", lw=0.8)
    ax_q.set(xlabel="time t (s)", ylabel="displacement (rad)", title="generalised displacements")
    ax_v.plot(frame["t"], frame["v1"], label="q₁'", lw=0.8)
    ax_v.plot(frame["t"], frame["v2"], label="q₂'", lw=0.8)
    ax_v.set(xlabel="time t (s)", ylabel="rate (rad/s)", title="rates of generalised displacements")
    ax_p1.plot(frame["q1"], frame["v1"], lw=0.6, color="C0")
    ax_p1.set(xlabel="q₁ (rad)", ylabel="q₁' (rad/s)", title="phase plane of q₁")
    ax_p2.plot(frame["q2"], frame["v2"], lw=0.6, color="C1")
    ax_p2.set(xlabel="q₂ (rad)", ylabel="q₂' (rad/s)", title="phase plane of q₂")
    for ax in (ax_q, ax_v):
        ax.legend(loc="upper right")
    for ax in (ax_q, ax_v, ax_p1, ax_p2):
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    return fig
