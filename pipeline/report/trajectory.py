"""One run's trajectory as a table and as the paper's Figure 2/3 layout, for any
number N of coordinates.

The table has columns t (s), q1..qN (rad), v1..vN (rad/s) and carries its metadata
in ``frame.attrs`` (kept by ``to_parquet``/``read_parquet``): the model, the
parameter values, the initial state and the unit of every column.

The figure has the displacements q_i(t) and the rates q_i'(t) side by side, and
under them the phase planes q_i-q_i' of up to three coordinates (all of them for
N <= 3; else the first, a middle one and the last). One legend under the panels,
never over the data. Returned, never saved or shown (headless). Plotting only: no
physics is imported.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib as mpl
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator, ScalarFormatter

#: Most phase planes in the figure.
MAX_PHASE_PLANES = 3
FIGSIZE = (11.0, 7.5)


def trajectory_columns(n_dof: int) -> tuple[str, ...]:
    """t, q1..qN, v1..vN."""
    return ("t", *(f"q{i}" for i in range(1, n_dof + 1)), *(f"v{i}" for i in range(1, n_dof + 1)))


#: The two-coordinate columns (the ziegler model).
TRAJECTORY_COLUMNS = trajectory_columns(2)


def trajectory_frame(
    t: np.ndarray,
    y: np.ndarray,
    *,
    model: str | Mapping[str, object] | None = None,
    parameters: Mapping[str, float] | None = None,
    initial: Mapping[str, float] | None = None,
    units: Mapping[str, str] | None = None,
    **extra: object,
) -> pd.DataFrame:
    """Columns t (s), q1..qN (rad), v1..vN (rad/s) from times (M,) and states
    (M, 2N), rows q1..qN then v1..vN as in the models. ``model`` (its key or
    {name, variant, n_links}), ``parameters`` and ``initial`` values, parameter
    ``units`` and any ``extra`` JSON-able items go to ``frame.attrs``."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if y.ndim != 2 or y.shape[0] != t.shape[0] or y.shape[1] % 2:
        raise ValueError(f"y must be (M, 2N) with M = len(t) = {t.shape[0]}, got {y.shape}")
    n = y.shape[1] // 2
    columns = {"t": t}
    columns.update({f"q{i + 1}": y[:, i] for i in range(n)})
    columns.update({f"v{i + 1}": y[:, n + i] for i in range(n)})
    frame = pd.DataFrame(columns)
    column_units = {"t": "s", **{f"q{i + 1}": "rad" for i in range(n)}, **{f"v{i + 1}": "rad/s" for i in range(n)}}
    frame.attrs = {
        "n_dof": n,
        "units": column_units,
        **({"model": dict(model) if isinstance(model, Mapping) else str(model)} if model is not None else {}),
        **({"parameters": {k: float(v) for k, v in parameters.items()}} if parameters else {}),
        **({"initial": {k: float(v) for k, v in initial.items()}} if initial else {}),
        **({"parameter_units": dict(units)} if units else {}),
        **extra,
    }
    return frame


def _coordinates(frame: pd.DataFrame) -> list[int]:
    """Coordinate numbers 1..N present as q<i> and v<i> columns."""
    found = sorted(int(c[1:]) for c in frame.columns if str(c)[:1] == "q" and str(c)[1:].isdigit())
    return [i for i in found if f"v{i}" in frame]


def phase_coordinates(n: int, limit: int = MAX_PHASE_PLANES) -> list[int]:
    """The coordinates that get a phase plane: all up to ``limit``, else spread from the first to the last."""
    if n <= limit:
        return list(range(1, n + 1))
    return sorted({int(round(k)) for k in np.linspace(1, n, limit)})


def _ticks(ax) -> None:
    """Few ticks, scientific offsets for small numbers: labels never run into each other."""
    for axis, bins in ((ax.xaxis, 4), (ax.yaxis, 5)):
        axis.set_major_locator(MaxNLocator(nbins=bins, min_n_ticks=3))
        formatter = ScalarFormatter(useMathText=True)
        formatter.set_powerlimits((-2, 3))
        axis.set_major_formatter(formatter)


def trajectory_figure(
    frame: pd.DataFrame,
    title: str,
    *,
    coordinates: Sequence[int] | None = None,
    figsize: tuple[float, float] | None = None,
) -> Figure:
    """The paper's layout for N coordinates: displacements and rates against time,
    and the phase planes of ``coordinates`` (default :func:`phase_coordinates`)."""
    numbers = _coordinates(frame)
    if not numbers:
        raise ValueError("the trajectory frame has no q<i>/v<i> columns")
    phases = list(coordinates) if coordinates is not None else phase_coordinates(len(numbers))
    colours = mpl.rcParams["axes.prop_cycle"].by_key()["color"]
    colour = {i: colours[(i - 1) % len(colours)] for i in numbers}
    width = 0.8 if len(numbers) <= 3 else 0.6
    fig = Figure(figsize=figsize or FIGSIZE, layout="constrained")
    grid = fig.add_gridspec(2, 6)
    ax_q = fig.add_subplot(grid[0, :3])
    ax_v = fig.add_subplot(grid[0, 3:], sharex=ax_q)
    span = 6 // max(len(phases), 1)
    phase_axes = [fig.add_subplot(grid[1, k * span : (k + 1) * span]) for k in range(len(phases))]
    t = frame["t"].to_numpy(float)
    for i in numbers:
        ax_q.plot(t, frame[f"q{i}"], lw=width, color=colour[i])
        ax_v.plot(t, frame[f"v{i}"], lw=width, color=colour[i])
    ax_q.set(xlabel="time $t$ [s]", ylabel="displacement $q_i$ [rad]", title="generalised displacements")
    ax_v.set(xlabel="time $t$ [s]", ylabel=r"rate $\dot q_i$ [rad/s]", title="rates of the displacements")
    for ax, i in zip(phase_axes, phases, strict=True):
        ax.plot(frame[f"q{i}"], frame[f"v{i}"], lw=0.6, color=colour[i])
        ax.plot(frame[f"q{i}"].iloc[:1], frame[f"v{i}"].iloc[:1], marker="o", ms=4, color="black", ls="none")
        ax.set(xlabel=f"$q_{{{i}}}$ [rad]", ylabel=rf"$\dot q_{{{i}}}$ [rad/s]", title=f"phase plane of $q_{{{i}}}$")
    for ax in (ax_q, ax_v, *phase_axes):
        ax.grid(alpha=0.3)
        _ticks(ax)
    handles = [Line2D([], [], color=colour[i], lw=1.5, label=f"$q_{{{i}}}$, $\\dot q_{{{i}}}$") for i in numbers]
    handles.append(Line2D([], [], color="black", marker="o", ms=4, ls="none", label="start"))
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 8), frameon=False)
    fig.suptitle(title)
    return fig


def trajectory_title(
    model: str,
    parameters: Mapping[str, float],
    label: str,
    initial: Mapping[str, float] | None = None,
    symbols: Mapping[str, str] | None = None,
    units: Mapping[str, str] | None = None,
    per_line: int = 6,
) -> str:
    """A title naming the model, every parameter value (with its mathtext symbol and
    unit when given) and the outcome, wrapped ``per_line`` values a line."""
    symbols, units = dict(symbols or {}), dict(units or {})
    items = []
    for name, value in parameters.items():
        symbol = f"${symbols[name]}$" if symbols.get(name) else name
        unit = units.get(name, "")
        items.append(f"{symbol} = {value:g}" + (f" {unit}" if unit else ""))
    if initial:
        q = [f"{v:g}" for k, v in initial.items() if k.startswith("q")]
        v = [f"{v:g}" for k, v in initial.items() if k.startswith("v")]
        items.append(f"$q(0)$ = ({', '.join(q)}) rad")
        if any(float(x) != 0 for x in v):
            items.append(rf"$\dot q(0)$ = ({', '.join(v)}) rad/s")
    lines = [", ".join(items[k : k + per_line]) for k in range(0, len(items), per_line)]
    return f"{model}: " + ",\n".join(lines) + f" → {label}"
