"""Charts of a results table: stability and amplitude maps, bifurcation and growth
charts, the damping-distribution chart, and atomic figure saving.

Every chart takes the results DataFrame (``pipeline.study.store.COLUMNS``) and returns a
:class:`matplotlib.figure.Figure` built with the object-oriented API (no pyplot, so
it is headless and keeps no global state); nothing is saved or shown except by
:func:`save_figure`. The linear theory drawn over the simulated labels (flutter
boundary, undamped and vanishing-damping loads) is computed finely from
``pipeline.analysis.linear``, never read off the simulation grid, so the two are independent.

Artists a caller (or a test) may look for carry a ``gid``:

    labels                  the QuadMesh of label colours (stability map)
    amplitude               the QuadMesh of limit-cycle amplitudes (amplitude map)
    inferred                hatching over cells filled by adaptive refinement
    flutter_boundary        the linear flutter boundary line(s) (Line2D)
    undamped_load           the undamped flutter load lam_cr(mu = 0) (dashed)
    vanishing_damping_limit lim mu -> 0+ of lam_cr (dashed)
    paper_case              the paper's two cases (markers)
    flutter_load            the linear flutter load in 1-D charts (vertical line)
    hopf_prediction         the Hopf normal-form amplitude curves
    measured_q1/q2, growth_rate, linear_abscissa   the 1-D data series
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.collections import PatchCollection
from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle
from matplotlib.patheffects import Normal, Stroke

from pipeline.classification.classify import LABELS
from pipeline.analysis.linear import flutter_load, vanishing_damping_load
from pipeline.models.legacy import INITIAL_NAMES, PAPER_PARAMETERS, PARAMETER_NAMES
from pipeline.study.store import atomic_path

#: Names that can be chart axes (the grid axes of a sweep).
AXIS_NAMES: tuple[str, ...] = PARAMETER_NAMES + INITIAL_NAMES

#: One fixed colour per label across every chart (Okabe-Ito palette, colour-blind safe).
LABEL_COLOURS: dict[str, str] = {
    "stable": "#0072B2",  # blue
    "limit_cycle": "#E69F00",  # orange
    "flutter": "#D55E00",  # vermillion
    "neutral": "#009E73",  # bluish green
    "undetermined": "#D9D9D9",  # light grey
}

#: Axis labels with symbols and units.
AXIS_LABELS: dict[str, str] = {
    "lam": "load λ = F L / k₁",
    "mu": "damping μ (1/s)",
    "c": "stiffness c (1/s²)",
    "kappa": "stiffness ratio κ = k₂/k₁",
    "beta": "damping ratio β = μ₂/μ₁",
    "gamma": "gravity γ = g/L (1/s²)",
    "q1_0": "initial q₁(0) (rad)",
    "q2_0": "initial q₂(0) (rad)",
    "v1_0": "initial q₁'(0) (rad/s)",
    "v2_0": "initial q₂'(0) (rad/s)",
    "amplitude": "amplitude (rad)",
    "amplitude_q1": "amplitude max |q₁| (rad)",
    "amplitude_q2": "amplitude max |q₂| (rad)",
    "limit_cycle_amplitude": "limit-cycle amplitude max(|q₁|, |q₂|) (rad)",
    "rate": "rate (1/s)",
    "growth_rate": "envelope growth rate (1/s)",
    "linear_abscissa": "linear spectral abscissa (1/s)",
    "period": "period (s)",
    "escape_time": "escape time (s)",
    "lam_0": "vanishing-damping flutter load λ₀",
}

#: Short symbols (titles, legends) and units of the axis names.
SYMBOLS: dict[str, str] = {
    "lam": "λ",
    "mu": "μ",
    "c": "c",
    "kappa": "κ",
    "beta": "β",
    "gamma": "γ",
    "q1_0": "q₁(0)",
    "q2_0": "q₂(0)",
    "v1_0": "q₁'(0)",
    "v2_0": "q₂'(0)",
}
UNITS: dict[str, str] = {
    "lam": "",
    "mu": "1/s",
    "c": "1/s²",
    "kappa": "",
    "beta": "",
    "gamma": "1/s²",
    "q1_0": "rad",
    "q2_0": "rad",
    "v1_0": "rad/s",
    "v2_0": "rad/s",
}

#: Resolution of the linear theory drawn over the maps (data, not literals in code).
FINE: dict[str, int] = {
    "line_points": 400,  # points along a boundary curve lam_cr(other axis)
    "contour_points": 40,  # points per axis of the lam_cr(x, y) grid contoured at fixed lam
    "reference_points": 120,  # points of the vanishing-damping curve when it varies along an axis
}

#: The paper's two cases: (lam, mu, legend label, marker).
PAPER_CASES: tuple[tuple[float, float, str, str], ...] = (
    (1.0, 0.1, "paper: stable", "o"),
    (4.0, 2.0, "paper: limit cycle", "*"),
)

#: Physical lower bounds of the parameters for the fine theory curves: (bound, inclusive).
#: mu = 0 is excluded from the damped boundary: lam_cr jumps there to the undamped
#: load (Ziegler's paradox), which is drawn as its own reference line.
_DOMAIN: dict[str, tuple[float, bool]] = {
    "mu": (0.0, False),
    "c": (0.0, False),
    "kappa": (0.0, False),
    "beta": (0.0, True),
}

SAVE_FORMATS: tuple[str, ...] = ("png", "svg", "pdf")
SAVE_DPI = 120
FIGSIZE = (9.0, 5.5)
_HALO = [Stroke(linewidth=3.6, foreground="white", alpha=0.7), Normal()]  # readable on any cell colour
BOUNDARY_STYLE = {"color": "black", "linewidth": 2.2, "path_effects": _HALO}
UNDAMPED_STYLE = {"color": "black", "linewidth": 1.4, "linestyle": (0, (6, 3)), "path_effects": _HALO}
VANISHING_STYLE = {"color": "black", "linewidth": 1.4, "linestyle": (0, (1.5, 1.5)), "path_effects": _HALO}
#: Colours of the finite-mu curves of the damping chart (Paul Tol's muted, unlike any label colour).
CURVE_COLOURS = ("#332288", "#882255", "#999933", "#44AA99", "#AA4499", "#661100")
MASKED_COLOUR = "#EEEEEE"


# --------------------------------------------------------------------------- helpers


def swept_axes(frame: pd.DataFrame) -> list[str]:
    """The axis names (PARAMETER_NAMES + INITIAL_NAMES order) with more than one value."""
    return [name for name in AXIS_NAMES if frame[name].nunique(dropna=True) > 1]


def _fmt(value: float) -> str:
    return f"{float(value):.4g}"


def _quantity(name: str, value: float) -> str:
    unit = UNITS.get(name, "")
    return f"{SYMBOLS.get(name, name)} = {_fmt(value)}" + (f" {unit}" if unit else "")


def _models(frame: pd.DataFrame) -> list[str]:
    return [str(m) for m in pd.unique(frame["model"].dropna())]


def _select(frame: pd.DataFrame, keep: list[str]) -> tuple[pd.DataFrame, list[str]]:
    """Rows at the first value of every swept axis not in ``keep`` (and of the first
    model, if the table holds several), with notes saying what was fixed."""
    notes = []
    models = _models(frame)
    if len(models) > 1:
        frame = frame[frame["model"].astype(str) == models[0]]
        notes.append(f"model {models[0]} of {', '.join(models)}")
    for name in swept_axes(frame):
        if name in keep:
            continue
        values = np.sort(frame[name].dropna().unique())
        frame = frame[frame[name] == values[0]]
        notes.append(f"{_quantity(name, values[0])} (first of {values.size})")
    return frame, notes


def _fixed(frame: pd.DataFrame, exclude: list[str]) -> dict[str, float]:
    """The value of every axis name not in ``exclude`` (single-valued after _select)."""
    return {name: float(frame[name].iloc[0]) for name in AXIS_NAMES if name not in exclude}


def _title(kind: str, frame: pd.DataFrame, axes: list[str], fixed: dict[str, float], notes: list[str]) -> str:
    models = _models(frame)
    model = models[0] if models else "unknown"
    initial = ", ".join(_quantity(n, fixed[n]) for n in INITIAL_NAMES if n not in axes)
    params = ", ".join(_quantity(n, fixed[n]) for n in PARAMETER_NAMES if n not in axes)
    lines = [f"{kind}: {model} model"]
    if initial:
        lines.append(f"initial {initial}")
    if params:
        lines.append(f"fixed {params}")
    if notes:
        lines.append("at " + "; ".join(notes))
    return "\n".join(lines)


def _spacing_log(values: np.ndarray) -> bool:
    """True when sorted distinct ``values`` are geometrically spaced: constant ratio, or
    (a locally refined log grid) log steps that are all the largest one over powers of
    two while the linear steps are not."""
    v = np.asarray(values, dtype=float)
    if v.size < 3 or np.any(v <= 0):
        return False
    log_steps = np.diff(np.log(v))
    lin_steps = np.diff(v)
    if np.allclose(log_steps, log_steps[0], rtol=1e-6, atol=0):
        return True
    if np.allclose(lin_steps, lin_steps[0], rtol=1e-6, atol=0):
        return False

    def dyadic(steps: np.ndarray) -> bool:
        k = np.log2(steps.max() / steps)
        return bool(np.allclose(k, np.round(k), atol=1e-6))

    return dyadic(log_steps) and not dyadic(lin_steps)


def _edges(values: np.ndarray, log: bool) -> np.ndarray:
    """Cell edges around sorted centres: midpoints (of the logs on a log axis), the
    outer edges half a step beyond the end centres."""
    v = np.log(values) if log else np.asarray(values, dtype=float)
    mid = 0.5 * (v[1:] + v[:-1])
    edges = np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])
    return np.exp(edges) if log else edges


def _fine(lo: float, hi: float, log: bool, n: int, name: str) -> np.ndarray:
    """n points spanning [lo, hi] (geometric on a log axis), the range first clipped
    to the physical domain of ``name`` (an excluded bound itself is left out)."""
    bound, inclusive = _DOMAIN.get(name, (-np.inf, True))
    if hi <= bound:
        return np.empty(0)
    if lo <= bound:
        lo = bound
        if not inclusive:
            return (np.geomspace(lo, hi, n + 1) if log else np.linspace(lo, hi, n + 1))[1:]
    return np.geomspace(lo, hi, n) if log else np.linspace(lo, hi, n)


def _linear_kwargs(fixed: dict[str, float], **override: np.ndarray | float) -> dict[str, np.ndarray | float]:
    """Keyword arguments of flutter_load (mu, c, kappa, beta, gamma) from fixed values."""
    values = {name: fixed.get(name) for name in ("mu", "c", "kappa", "beta", "gamma")}
    values.update(override)
    return values


@dataclass
class _Plane:
    """A two-axis view of a results table: the grid, its cell edges and scales."""

    frame: pd.DataFrame
    x: str
    y: str
    xv: np.ndarray
    yv: np.ndarray
    xe: np.ndarray
    ye: np.ndarray
    xlog: bool
    ylog: bool
    ix: np.ndarray
    iy: np.ndarray
    fixed: dict[str, float]
    notes: list[str]

    def grid(self, values: np.ndarray) -> np.ma.MaskedArray:
        """Per-row ``values`` as a (ny, nx) masked array (missing cells masked)."""
        out = np.full((self.yv.size, self.xv.size), np.nan)
        out[self.iy, self.ix] = values
        return np.ma.masked_invalid(out)

    @property
    def xlim(self) -> tuple[float, float]:
        return float(self.xe[0]), float(self.xe[-1])

    @property
    def ylim(self) -> tuple[float, float]:
        return float(self.ye[0]), float(self.ye[-1])


def _plane(frame: pd.DataFrame, x: str | None, y: str | None) -> _Plane:
    swept = swept_axes(frame)
    if len(swept) < 2:
        raise ValueError(f"a map needs two swept axes; this table sweeps {swept or 'none'}")
    for name in (x, y):
        if name is not None and name not in swept:
            raise ValueError(f"axis {name!r} is not swept in this table; swept axes: {', '.join(swept)}")
    if x is None and y is None:
        x, y = ("lam", next(n for n in swept if n != "lam")) if "lam" in swept else (swept[0], swept[1])
    elif x is None:
        x = "lam" if ("lam" in swept and y != "lam") else next(n for n in swept if n != y)
    elif y is None:
        y = next(n for n in swept if n != x)
    if x == y:
        raise ValueError(f"x and y must differ, got {x!r} twice")
    sub, notes = _select(frame, [x, y])
    xv = np.sort(sub[x].unique())
    yv = np.sort(sub[y].unique())
    xlog, ylog = _spacing_log(xv), _spacing_log(yv)
    return _Plane(
        frame=sub,
        x=x,
        y=y,
        xv=xv,
        yv=yv,
        xe=_edges(xv, xlog),
        ye=_edges(yv, ylog),
        xlog=xlog,
        ylog=ylog,
        ix=np.searchsorted(xv, sub[x].to_numpy()),
        iy=np.searchsorted(yv, sub[y].to_numpy()),
        fixed=_fixed(sub, [x, y]),
        notes=notes,
    )


def _new_axes(figsize: tuple[float, float] = FIGSIZE):
    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.add_subplot()


def _frame_axes(ax, plane: _Plane) -> None:
    ax.set_xscale("log" if plane.xlog else "linear")
    ax.set_yscale("log" if plane.ylog else "linear")
    ax.set_xlim(*plane.xlim)
    ax.set_ylim(*plane.ylim)
    ax.set_xlabel(AXIS_LABELS.get(plane.x, plane.x))
    ax.set_ylabel(AXIS_LABELS.get(plane.y, plane.y))


def _straight(ax, name_on_x: bool, value: float, **kwargs) -> Line2D:
    return ax.axvline(value, **kwargs) if name_on_x else ax.axhline(value, **kwargs)


def _curve(ax, lam_on_x: bool, lam: np.ndarray, other: np.ndarray, **kwargs) -> Line2D:
    (line,) = ax.plot(lam, other, **kwargs) if lam_on_x else ax.plot(other, lam, **kwargs)
    return line


def _boundary(ax, plane: _Plane) -> list[Line2D]:
    """The linear flutter boundary, computed finely from flutter_load, as Line2D
    artists with gid 'flutter_boundary' (first one labelled for the legend)."""
    style = dict(BOUNDARY_STYLE, gid="flutter_boundary", label="linear flutter boundary", zorder=5)
    fixed = plane.fixed
    if "lam" in (plane.x, plane.y):
        lam_on_x = plane.x == "lam"
        other = plane.y if lam_on_x else plane.x
        lo, hi = plane.ylim if lam_on_x else plane.xlim
        log = plane.ylog if lam_on_x else plane.xlog
        if other in PARAMETER_NAMES:
            points = _fine(lo, hi, log, FINE["line_points"], other)
            lam_cr = flutter_load(**_linear_kwargs(fixed, **{other: points}))
            return [_curve(ax, lam_on_x, lam_cr, points, **style)]
        lam_cr = float(flutter_load(**_linear_kwargs(fixed))[0])
        return [_straight(ax, lam_on_x, lam_cr, **style)] if np.isfinite(lam_cr) else []
    # lam fixed: the contour lam_cr(x, y) = lam on a fine grid.
    params = [name for name in (plane.x, plane.y) if name in PARAMETER_NAMES]
    if not params:
        return []  # lam_cr does not depend on initial values: no boundary in this plane
    n = FINE["contour_points"] if len(params) == 2 else FINE["line_points"]
    xs = _fine(*plane.xlim, plane.xlog, n, plane.x) if plane.x in params else np.array(plane.xlim)
    ys = _fine(*plane.ylim, plane.ylog, n, plane.y) if plane.y in params else np.array(plane.ylim)
    if xs.size < 2 or ys.size < 2:
        return []
    if len(params) == 2:
        gx, gy = np.meshgrid(xs, ys)
        lam_cr = flutter_load(**_linear_kwargs(fixed, **{plane.x: gx.ravel(), plane.y: gy.ravel()}))
        lam_cr = lam_cr.reshape(gx.shape)
    else:
        along = xs if plane.x in params else ys
        line = flutter_load(**_linear_kwargs(fixed, **{params[0]: along}))
        lam_cr = np.tile(line, (ys.size, 1)) if plane.x in params else np.tile(line[:, None], (1, xs.size))
    import contourpy

    # Contour in the plotted coordinates (logs on log axes) so segments are straight there.
    cx = np.log(xs) if plane.xlog else xs
    cy = np.log(ys) if plane.ylog else ys
    generator = contourpy.contour_generator(cx, cy, np.ma.masked_invalid(lam_cr), line_type="Separate")
    lines = []
    for segment in generator.lines(fixed["lam"]):
        sx = np.exp(segment[:, 0]) if plane.xlog else segment[:, 0]
        sy = np.exp(segment[:, 1]) if plane.ylog else segment[:, 1]
        (line,) = ax.plot(sx, sy, **style)
        style["label"] = "_nolegend_"
        lines.append(line)
    return lines


def _references(ax, plane: _Plane) -> None:
    """Undamped load (mu = 0) and vanishing-damping limit as dashed lines, where lam
    is an axis: straight with their value when constant along the other axis, else
    curves of the other axis."""
    if "lam" not in (plane.x, plane.y):
        return
    lam_on_x = plane.x == "lam"
    other = plane.y if lam_on_x else plane.x
    lo, hi = plane.ylim if lam_on_x else plane.xlim
    log = plane.ylog if lam_on_x else plane.xlog
    varies = other in PARAMETER_NAMES and other != "mu"
    specs = (
        (
            "undamped_load",
            "undamped",
            UNDAMPED_STYLE,
            FINE["line_points"],
            lambda over: flutter_load(**_linear_kwargs(plane.fixed, mu=0.0, **over)),
        ),
        (
            "vanishing_damping_limit",
            "vanishing damping",
            VANISHING_STYLE,
            FINE["reference_points"],
            lambda over: vanishing_damping_load(
                **{k: v for k, v in _linear_kwargs(plane.fixed, **over).items() if k != "mu"}
            ),
        ),
    )
    for gid, name, style, n, compute in specs:
        if varies:
            points = _fine(lo, hi, log, n, other)
            values = np.asarray(compute({other: points}), dtype=float)
            finite = values[np.isfinite(values)]
            if finite.size and np.ptp(finite) > 1e-9 * max(1.0, np.abs(finite).max()):
                _curve(
                    ax,
                    lam_on_x,
                    values,
                    points,
                    gid=gid,
                    label=f"{name} λ({SYMBOLS[other]})",
                    zorder=4,
                    **style,
                )
                continue
            value = float(finite[0]) if finite.size else np.nan
        else:
            value = float(np.asarray(compute({}))[0])
        if np.isfinite(value):
            _straight(ax, lam_on_x, value, gid=gid, label=f"{name} λ = {value:.4g}", zorder=4, **style)


def _paper_markers(ax, plane: _Plane) -> None:
    """The paper's two cases, where lam and mu are the axes, the fixed parameters are
    the paper's (c = kappa = beta = 1, gamma = 0) and the case lies in the plotted range."""
    if {plane.x, plane.y} != {"lam", "mu"}:
        return
    if any(not np.isclose(plane.fixed[n], PAPER_PARAMETERS[n]) for n in ("c", "kappa", "beta", "gamma")):
        return
    for lam, mu, label, marker in PAPER_CASES:
        px, py = (lam, mu) if plane.x == "lam" else (mu, lam)
        if plane.xlim[0] <= px <= plane.xlim[1] and plane.ylim[0] <= py <= plane.ylim[1]:
            ax.plot(
                [px],
                [py],
                linestyle="none",
                marker=marker,
                markersize=13 if marker == "*" else 9,
                markerfacecolor="white",
                markeredgecolor="black",
                markeredgewidth=1.5,
                gid="paper_case",
                label=label,
                zorder=6,
            )


def _inferred(ax, plane: _Plane) -> bool:
    """Hatch the cells filled by adaptive refinement; True if there were any."""
    mask = plane.frame["inferred"].to_numpy(dtype=bool)
    if not mask.any():
        return False
    rects = [
        Rectangle((plane.xe[i], plane.ye[j]), plane.xe[i + 1] - plane.xe[i], plane.ye[j + 1] - plane.ye[j])
        for i, j in zip(plane.ix[mask], plane.iy[mask], strict=True)
    ]
    ax.add_collection(
        PatchCollection(
            rects,
            facecolor="none",
            edgecolor=(0, 0, 0, 0.35),
            linewidth=0,
            hatch="///",
            gid="inferred",
            zorder=3,
        )
    )
    return True


def _label_codes(labels: pd.Series) -> np.ndarray:
    """Index into LABELS per row (NaN for a missing or unknown label)."""
    lookup = {name: float(i) for i, name in enumerate(LABELS)}
    return np.array([lookup.get(str(v), np.nan) if pd.notna(v) else np.nan for v in labels], dtype=float)


def _legend(ax, extra: list, **kwargs) -> None:
    handles, _ = ax.get_legend_handles_labels()
    ax.legend(
        handles=extra + handles,
        loc="upper left",
        bbox_to_anchor=(1.02, 1.0),
        borderaxespad=0.0,
        fontsize="small",
        **kwargs,
    )


# --------------------------------------------------------------------------- maps


def stability_map(frame: pd.DataFrame, x: str | None = None, y: str | None = None) -> Figure:
    """Label of every grid cell over two swept axes (default: lam on x and the other
    swept axis on y; without lam the first two swept), with the linear flutter
    boundary, the undamped and vanishing-damping loads and the paper's cases."""
    plane = _plane(frame, x, y)
    fig, ax = _new_axes()
    codes = _label_codes(plane.frame["label"])
    cmap = ListedColormap([LABEL_COLOURS[name] for name in LABELS])
    norm = BoundaryNorm(np.arange(len(LABELS) + 1) - 0.5, len(LABELS))
    ax.pcolormesh(
        plane.xe,
        plane.ye,
        plane.grid(codes),
        cmap=cmap,
        norm=norm,
        shading="flat",
        edgecolors="face",
        gid="labels",
    )
    present = [name for i, name in enumerate(LABELS) if np.any(codes == i)]
    patches = [Patch(facecolor=LABEL_COLOURS[name], edgecolor="0.3", label=name) for name in present]
    if _inferred(ax, plane):
        patches.append(Patch(facecolor="white", edgecolor="0.4", hatch="///", label="inferred (refinement)"))
    _boundary(ax, plane)
    _references(ax, plane)
    _paper_markers(ax, plane)
    _frame_axes(ax, plane)
    _legend(ax, patches)
    ax.set_title(_title("Stability map", plane.frame, [plane.x, plane.y], plane.fixed, plane.notes), fontsize="medium")
    return fig


def amplitude_map(frame: pd.DataFrame, x: str | None = None, y: str | None = None) -> Figure:
    """Limit-cycle amplitude max(amplitude_q1, amplitude_q2) (rad) over two swept axes,
    on cells labelled limit_cycle; other cells grey; with the linear flutter boundary."""
    plane = _plane(frame, x, y)
    fig, ax = _new_axes()
    sub = plane.frame
    cycle = (sub["label"].astype(str) == "limit_cycle").to_numpy()
    amplitude = np.fmax(sub["amplitude_q1"].to_numpy(float), sub["amplitude_q2"].to_numpy(float))
    values = np.where(cycle & np.isfinite(amplitude), amplitude, np.nan)
    background = ListedColormap([MASKED_COLOUR])
    ax.pcolormesh(
        plane.xe,
        plane.ye,
        plane.grid(np.zeros(len(sub))),
        cmap=background,
        shading="flat",
        edgecolors="face",
        gid="no_limit_cycle",
    )
    finite = values[np.isfinite(values)]
    if finite.size and finite.min() > 0 and finite.max() / finite.min() > 100:
        norm = LogNorm(finite.min(), finite.max())
    elif finite.size:
        norm = Normalize(finite.min(), finite.max() if finite.max() > finite.min() else finite.min() + 1e-12)
    else:
        norm = Normalize(0.0, 1.0)
    mesh = ax.pcolormesh(
        plane.xe,
        plane.ye,
        plane.grid(values),
        cmap="viridis",
        norm=norm,
        shading="flat",
        edgecolors="face",
        gid="amplitude",
    )
    fig.colorbar(mesh, ax=ax, label=AXIS_LABELS["limit_cycle_amplitude"], location="right")
    _boundary(ax, plane)
    _frame_axes(ax, plane)
    extra = [Patch(facecolor=MASKED_COLOUR, edgecolor="0.3", label="no limit cycle")]
    handles, _ = ax.get_legend_handles_labels()
    ax.legend(
        handles=extra + handles,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.13),
        ncols=3,
        fontsize="small",
        borderaxespad=0.0,
    )
    title = _title("Limit-cycle amplitude", sub, [plane.x, plane.y], plane.fixed, plane.notes)
    ax.set_title(title + ("" if finite.size else "\n(no limit cycles in this plane)"), fontsize="medium")
    return fig


# --------------------------------------------------------------------------- 1-D charts


def _line_view(frame: pd.DataFrame, axis: str) -> tuple[pd.DataFrame, dict[str, float], list[str]]:
    if axis not in AXIS_NAMES:
        raise ValueError(f"axis must be one of {', '.join(AXIS_NAMES)}, got {axis!r}")
    swept = swept_axes(frame)
    if axis not in swept:
        raise ValueError(f"axis {axis!r} is not swept in this table; swept axes: {', '.join(swept) or 'none'}")
    sub, notes = _select(frame, [axis])
    sub = sub.sort_values(axis, kind="stable")
    return sub, _fixed(sub, [axis]), notes


def _flutter_marks(ax, axis: str, fixed: dict[str, float], values: np.ndarray) -> None:
    """Vertical line(s) (gid 'flutter_load') where the linear theory loses stability
    along ``axis``: lam_cr itself on a lam axis; on a parameter axis the crossings of
    lam_cr(axis) with the fixed lam, found on a fine grid."""
    if axis == "lam":
        lam_cr = float(flutter_load(**_linear_kwargs(fixed))[0])
        if np.isfinite(lam_cr):
            ax.axvline(
                lam_cr,
                color="black",
                linewidth=1.5,
                linestyle="--",
                gid="flutter_load",
                label=f"linear flutter load λ = {lam_cr:.4g}",
                zorder=4,
            )
        return
    if axis not in PARAMETER_NAMES:
        return
    log = _spacing_log(np.unique(values))
    points = _fine(values.min(), values.max(), log, FINE["line_points"], axis)
    if points.size < 2:
        return
    excess = flutter_load(**_linear_kwargs(fixed, **{axis: points})) - fixed["lam"]
    label = f"linear flutter boundary (λ_cr = {fixed['lam']:.4g})"
    for i in np.flatnonzero(
        np.isfinite(excess[:-1]) & np.isfinite(excess[1:]) & (np.sign(excess[:-1]) != np.sign(excess[1:]))
    ):
        t = excess[i] / (excess[i] - excess[i + 1])
        at = points[i] + t * (points[i + 1] - points[i])
        ax.axvline(at, color="black", linewidth=1.5, linestyle="--", gid="flutter_load", label=label, zorder=4)
        label = "_nolegend_"


def _hopf_point_for(frame: pd.DataFrame, fixed: dict[str, float]):
    """The Hopf point of the table's fixed parameters, or None when pipeline.analysis.hopf is
    unavailable or declines (ValueError: no damping, no flutter load)."""
    if not fixed.get("mu", 0.0) > 0:
        return None
    try:
        from pipeline.analysis.hopf import hopf_point

        models = _models(frame)
        return hopf_point(
            fixed["mu"], fixed["c"], fixed["kappa"], fixed["beta"], fixed["gamma"], models[0] if models else "cubic"
        )
    except (ImportError, ValueError):
        return None


def _hopf_curves(ax, sub: pd.DataFrame, fixed: dict[str, float]) -> None:
    """Hopf normal-form prediction amp ~ sqrt(lam - lam_cr) from lam_cr to the largest
    plotted lam, skipped silently if pipeline.analysis.hopf is unavailable or declines
    (ValueError), and where it predicts no stable cycle (NaN amplitudes)."""
    point = _hopf_point_for(sub, fixed)
    if point is None:
        return
    lam_cr = float(point.lam_cr)
    if not np.isfinite(lam_cr):
        return
    lam_max = float(sub["lam"].max())
    if not lam_max > lam_cr:
        return
    fine = np.linspace(lam_cr, lam_max, FINE["line_points"])
    try:
        amps = np.broadcast_to(np.asarray(point.predicted_amplitude(fine), dtype=float), (2, fine.size))
    except ValueError:
        return
    kind = str(getattr(point, "type", "")).split(".")[-1].lower()
    for curve, name, style in ((amps[0], "q₁", "-"), (amps[1], "q₂", ":")):
        ok = np.isfinite(curve)
        if ok.sum() < 2:
            continue  # NaN: no stable cycle predicted (subcritical or degenerate)
        ax.plot(
            fine[ok],
            curve[ok],
            color="#333333",
            linewidth=1.3,
            linestyle=style,
            gid="hopf_prediction",
            label=f"Hopf prediction {name}" + (f" ({kind})" if kind else ""),
            zorder=3,
        )


def _label_patches(labels: pd.Series) -> list[Patch]:
    present = set(labels.astype(str))
    return [Patch(facecolor=LABEL_COLOURS[n], edgecolor="0.3", label=n) for n in LABELS if n in present]


def _colours(labels: pd.Series) -> list[str]:
    return [LABEL_COLOURS.get(str(v), "#000000") for v in labels]


def bifurcation_chart(frame: pd.DataFrame, axis: str = "lam", hopf: bool = True, log_y: bool = False) -> Figure:
    """amplitude_q1 and amplitude_q2 against one swept axis (rows at the first value of
    any other swept axis), points coloured by label, with the linear flutter load and,
    if ``hopf`` and pipeline.analysis.hopf is available and mu > 0, the Hopf amplitude curves.
    ``log_y``: a log amplitude axis (decayed runs then show how far they decayed);
    linear by default, the bifurcation diagram's usual form where the sqrt branch shows."""
    sub, fixed, notes = _line_view(frame, axis)
    fig, ax = _new_axes()
    xs = sub[axis].to_numpy(float)
    colours = np.array(_colours(sub["label"]), dtype=object)
    for column, marker in (("amplitude_q1", "o"), ("amplitude_q2", "s")):
        amp = sub[column].to_numpy(float)
        ok = np.isfinite(amp)
        ax.scatter(
            xs[ok],
            amp[ok],
            c=list(colours[ok]),
            marker=marker,
            s=36,
            edgecolors="black",
            linewidths=0.6,
            gid=f"measured_{column[-2:]}",
            zorder=5,
        )
    _flutter_marks(ax, axis, fixed, xs)
    if hopf and axis == "lam":
        _hopf_curves(ax, sub, fixed)
    if log_y:
        ax.set_yscale("log")
    if _spacing_log(np.unique(xs)):
        ax.set_xscale("log")
    ax.set_xlabel(AXIS_LABELS.get(axis, axis))
    ax.set_ylabel(AXIS_LABELS["amplitude"])
    markers = [
        Line2D(
            [],
            [],
            linestyle="none",
            marker=m,
            markerfacecolor="white",
            markeredgecolor="black",
            label=f"measured max |{n}|",
        )
        for m, n in (("o", "q₁"), ("s", "q₂"))
    ]
    _legend(ax, _label_patches(sub["label"]) + markers)
    ax.set_title(_title("Bifurcation chart", sub, [axis], fixed, notes), fontsize="medium")
    return fig


def growth_rate_chart(frame: pd.DataFrame, axis: str = "lam") -> Figure:
    """Measured envelope growth rate (points coloured by label) and the linear
    spectral abscissa (line) against one swept axis: the linear check."""
    sub, fixed, notes = _line_view(frame, axis)
    fig, ax = _new_axes()
    xs = sub[axis].to_numpy(float)
    rate = sub["growth_rate"].to_numpy(float)
    abscissa = sub["linear_abscissa"].to_numpy(float)
    ok = np.isfinite(rate)
    colours = np.array(_colours(sub["label"]), dtype=object)
    ax.axhline(0.0, color="0.6", linewidth=0.8, zorder=1)
    ax.plot(
        xs,
        abscissa,
        color="black",
        linewidth=1.5,
        marker="x",
        markersize=5,
        gid="linear_abscissa",
        label="linear spectral abscissa",
        zorder=3,
    )
    ax.scatter(
        xs[ok],
        rate[ok],
        c=list(colours[ok]),
        marker="o",
        s=40,
        edgecolors="black",
        linewidths=0.6,
        gid="growth_rate",
        zorder=5,
    )
    _flutter_marks(ax, axis, fixed, xs)
    if _spacing_log(np.unique(xs)):
        ax.set_xscale("log")
    ax.set_xlabel(AXIS_LABELS.get(axis, axis))
    ax.set_ylabel(AXIS_LABELS["rate"])
    measured = Line2D(
        [],
        [],
        linestyle="none",
        marker="o",
        markerfacecolor="white",
        markeredgecolor="black",
        label="measured envelope growth rate",
    )
    _legend(ax, _label_patches(sub["label"]) + [measured])
    ax.set_title(_title("Growth rate vs linear theory", sub, [axis], fixed, notes), fontsize="medium")
    return fig


def damping_distribution_chart(
    beta: np.ndarray,
    lam_0: np.ndarray,
    lam_undamped: float,
    mu_curves: dict[float, np.ndarray] | None = None,
) -> Figure:
    """The vanishing-damping limit lam_0(beta) on a log beta axis against the undamped
    load (horizontal line), shaded where damping destabilises (lam_0 < undamped) or
    stabilises; optional finite-mu boundaries lam_cr(beta) keyed by mu (1/s)."""
    beta = np.asarray(beta, dtype=float)
    lam_0 = np.asarray(lam_0, dtype=float)
    if beta.ndim != 1 or beta.shape != lam_0.shape or beta.size < 2:
        raise ValueError(f"beta and lam_0 must be 1-d arrays of one length >= 2, got {beta.shape} and {lam_0.shape}")
    if np.any(beta <= 0):
        raise ValueError("beta must be positive for a log axis")
    order = np.argsort(beta)
    beta, lam_0 = beta[order], lam_0[order]
    undamped = float(lam_undamped)
    fig, ax = _new_axes()
    ax.set_xscale("log")
    for where, colour, gid, label in (
        (lam_0 < undamped, LABEL_COLOURS["flutter"], "destabilising", "damping destabilises (λ₀ < undamped)"),
        (lam_0 > undamped, LABEL_COLOURS["stable"], "stabilising", "damping stabilises (λ₀ > undamped)"),
    ):
        if where.any():
            ax.fill_between(
                beta,
                lam_0,
                undamped,
                where=where,
                interpolate=True,
                color=colour,
                alpha=0.25,
                linewidth=0,
                gid=gid,
                label=label,
            )
    ax.axhline(
        undamped,
        gid="undamped_load",
        label=f"undamped λ = {undamped:.4g}",
        **{k: v for k, v in UNDAMPED_STYLE.items() if k != "path_effects"},
    )
    ax.plot(
        beta,
        lam_0,
        color="black",
        linewidth=2.0,
        gid="vanishing_damping_limit",
        label="vanishing-damping limit λ₀(β)",
    )
    for i, (mu, curve) in enumerate(sorted((mu_curves or {}).items())):
        curve = np.asarray(curve, dtype=float)
        if curve.shape != order.shape:
            raise ValueError(f"mu_curves[{mu!r}] has shape {curve.shape}, beta has {order.shape}")
        ax.plot(
            beta,
            curve[order],
            linewidth=1.3,
            color=CURVE_COLOURS[i % len(CURVE_COLOURS)],
            gid="finite_mu_boundary",
            label=f"flutter boundary at μ = {mu:g} 1/s",
        )
    ax.set_xlim(beta[0], beta[-1])
    ax.set_xlabel(AXIS_LABELS["beta"])
    ax.set_ylabel(AXIS_LABELS["lam_0"])
    _legend(ax, [])
    ax.set_title("Damping distribution: vanishing-damping flutter load λ₀(β) vs the undamped load", fontsize="medium")
    return fig


# --------------------------------------------------------------------------- dispatch, saving


def charts_for(frame: pd.DataFrame) -> dict[str, Figure]:
    """The charts that fit the table: one swept axis -> bifurcation and growth charts;
    two -> stability and amplitude maps; more -> the stability map of the first two
    at the first values of the others (said in its title); none -> {}."""
    swept = swept_axes(frame)
    if len(swept) == 1:
        return {
            "bifurcation": bifurcation_chart(frame, axis=swept[0]),
            "growth": growth_rate_chart(frame, axis=swept[0]),
        }
    if len(swept) == 2:
        return {"stability": stability_map(frame), "amplitude": amplitude_map(frame)}
    if len(swept) > 2:
        return {"stability": stability_map(frame)}
    return {}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def save_figure(fig: Figure, path: str | os.PathLike, fmt: str | None = None) -> Path:
    """Write ``fig`` as PNG, SVG or PDF (``fmt``, else the suffix of ``path``) at
    SAVE_DPI, atomically: to a temporary sibling, then os.replace. Creates parent
    directories; a path without suffix gets ``.fmt``. Returns the written path."""
    path = Path(path)
    suffix = path.suffix.lstrip(".").lower()
    chosen = (fmt or suffix).lower().lstrip(".")
    if chosen not in SAVE_FORMATS:
        raise ValueError(
            f"figure format must be one of {', '.join(SAVE_FORMATS)}, got {chosen or 'none'!r}"
            f" (from {'fmt' if fmt else 'the suffix of ' + str(path)})"
        )
    if not suffix:
        path = path.with_name(f"{path.name}.{chosen}")
    elif fmt and suffix != chosen:
        raise ValueError(f"fmt {chosen!r} contradicts the suffix of {path}; allowed: {', '.join(SAVE_FORMATS)}")
    tmp = atomic_path(path)  # creates the parent directories
    try:
        fig.savefig(tmp, format=chosen, dpi=SAVE_DPI)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file ordinary permissions
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def add_hopf_cycle(fig: Figure, frame: pd.DataFrame, initial: str = "q1_0") -> bool:
    """On a lam-q(0) stability map, draw the Hopf prediction of the limit-cycle
    amplitude of the same coordinate (q1 for a q1_0 axis, q2 for q2_0): initial
    states above the curve start outside the small cycle. Returns whether it drew."""
    ax = fig.axes[0]
    fixed = _fixed(frame, ["lam", initial])
    point = _hopf_point_for(frame, fixed) if initial in ("q1_0", "q2_0") else None
    if point is None:
        return False
    lam_max = float(frame["lam"].max())
    if not lam_max > point.lam_cr:
        return False
    fine = np.linspace(point.lam_cr, lam_max, FINE["line_points"])[1:]
    amplitude = point.predicted_amplitude(fine)[0 if initial == "q1_0" else 1]
    if not np.all(np.isfinite(amplitude)):
        return False
    ax.plot(
        fine,
        amplitude,
        color="black",
        lw=1.8,
        ls="-.",
        path_effects=_HALO,
        gid="hopf_prediction",
        label=f"Hopf cycle amplitude ({SYMBOLS.get(initial[:2], initial[:2])}), {point.type}",
    )
    handles, labels = ax.get_legend_handles_labels()
    legend = ax.get_legend()
    if legend is not None:
        extra = [h for h, lab in zip(handles, labels, strict=True) if lab.startswith("Hopf")]
        legend_handles = list(legend.legend_handles) + extra
        legend_texts = [t.get_text() for t in legend.get_texts()] + [h.get_label() for h in extra]
        ax.legend(legend_handles, legend_texts, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
    return True
