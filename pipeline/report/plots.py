"""Charts of a results table: label, value and amplitude maps, bifurcation and growth
charts, the damping-distribution chart, styles and atomic figure saving.

Plotting only: this module imports no physics (no ``pipeline.analysis``, no
``pipeline.models``). What it draws comes in as data:

* the table (a DataFrame with one row per grid point),
* a :class:`ChartLabels` (axis names, symbols, units, physical lower bounds), built
  from a model by :func:`axis_labels` (which only reads ``model.parameters`` and the
  model's coordinate and initial names) or guessed from the table by
  :func:`labels_from_frame`,
* optional theory, computed by the caller (``pipeline.report.charts``): a sequence
  of :class:`Curve` (lines, straight lines or markers, in the coordinates of named
  axes) and :class:`Contour` (a field contoured at a level).

Every chart returns a :class:`matplotlib.figure.Figure` built with the
object-oriented API (no pyplot: headless, no global state); nothing is saved or shown
except by :func:`save_figure`. Sizes and fonts follow the active matplotlib rcParams;
:func:`plot_style` activates the shipped ``default`` or one-column ``paper`` style.

Artists a caller (or a test) may look for carry a ``gid``: ``labels`` (the QuadMesh
of label colours), ``values`` (the QuadMesh of a value map), ``amplitude`` (the
QuadMesh of limit-cycle amplitudes), ``hatch-<label>`` (hatching over the cells of a
hatched label, e.g. ``hatch-flutter``), ``inferred`` (dots over cells filled by
adaptive refinement), ``measured-<coordinate>`` (1-D data series), and each theory
item's own ``gid`` (its role when it has none).
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import tempfile
import textwrap
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import matplotlib as mpl
import matplotlib.style
import numpy as np
import pandas as pd
from matplotlib.collections import PatchCollection
from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm, Normalize, TwoSlopeNorm, to_rgb
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle
from matplotlib.patheffects import Normal, Stroke
from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator, NullFormatter

# --------------------------------------------------------------------------- colours, styles

#: One fixed colour per label across every chart (Okabe-Ito palette, colour-blind safe).
LABEL_COLOURS: dict[str, str] = {
    "stable": "#0072B2",  # blue
    "limit_cycle": "#E69F00",  # orange
    "flutter": "#D55E00",  # vermillion
    "divergence": "#CC79A7",  # reddish purple
    "neutral": "#009E73",  # bluish green
    "undetermined": "#D9D9D9",  # light grey
}
#: A second cue besides colour: labels drawn hatched (flutter vs limit cycle differ
#: otherwise only in lightness). Inferred cells get dots, so the two never clash.
LABEL_HATCHES: dict[str, str] = {"flutter": "///", "divergence": "\\\\\\"}
INFERRED_HATCH = ".."
#: Colours of labels or categories this module does not know (Okabe-Ito's others).
EXTRA_COLOURS = ("#56B4E9", "#F0E442", "#000000", "#999999")
#: Colours of several theory curves of one chart (Paul Tol's muted, unlike any label colour).
CURVE_COLOURS = ("#332288", "#882255", "#117733", "#44AA99", "#AA4499", "#661100")
MASKED_COLOUR = "#F2F2F2"
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "<", ">", "h")

#: The theory roles and how they are drawn; a Curve's ``style`` overrides these.
_HALO = [Stroke(linewidth=2.8, foreground="white", alpha=0.6), Normal()]
ROLE_STYLES: dict[str, dict] = {
    "boundary": {"color": "black", "linewidth": 1.6, "path_effects": _HALO, "zorder": 5},
    "reference": {"color": "0.15", "linewidth": 0.8, "alpha": 0.85, "zorder": 4},
    "prediction": {"color": "#333333", "linewidth": 1.3, "linestyle": "-.", "zorder": 4},
    "case": {"linestyle": "none", "markerfacecolor": "white", "markeredgecolor": "black", "zorder": 6},
}
REFERENCE_DASHES = ((0, (5, 3)), (0, (1.2, 1.6)), (0, (6, 2, 1.2, 2)))

SAVE_FORMATS: tuple[str, ...] = ("png", "svg", "pdf")
SAVE_DPI = 150
STYLES: tuple[str, ...] = ("default", "paper")
#: Below this figure width (inches) legends go under the axes instead of beside them.
NARROW = 5.0


def style_path(name: str) -> Path:
    """The shipped matplotlib style file ``pipeline/report/style/<name>.mplstyle``."""
    if name not in STYLES:
        raise ValueError(f"style must be one of {', '.join(STYLES)}, got {name!r}")
    return Path(str(resources.files("pipeline.report").joinpath("style", f"{name}.mplstyle")))


@contextlib.contextmanager
def plot_style(name: str | None = "default", **rc) -> Iterator[None]:
    """Draw (and save) inside this context to use a shipped style (``default``, or
    ``paper``: one journal column, 8 pt text) plus any rcParams in ``rc``; None:
    matplotlib's own settings plus ``rc``."""
    styles = [str(style_path(name))] if name is not None else []
    with mpl.style.context(styles + ([rc] if rc else [])):
        yield


def style_dpi(default: float = SAVE_DPI) -> float:
    """The active style's ``savefig.dpi`` (``default`` when it says 'figure')."""
    dpi = mpl.rcParams["savefig.dpi"]
    return float(default if dpi == "figure" else dpi)


# --------------------------------------------------------------------------- metadata


_UNIT_POWERS = {"1/s": "s⁻¹", "1/s²": "s⁻²", "1/s^2": "s⁻²", "1/s2": "s⁻²"}


def _short_description(description: str) -> str:
    """The leading plain words of a description ('follower load F L / k1' -> 'follower load')."""
    words = []
    for token in description.split():
        if not re.fullmatch(r"\(?[a-z][a-z-]{2,}\)?[:,]?", token):
            break
        words.append(token.rstrip(":,"))
    return " ".join(words)


@dataclass(frozen=True)
class Quantity:
    """What a chart says about one name: ``symbol`` (matplotlib mathtext, without
    dollars), ``unit`` ("" when dimensionless) and a short ``description``."""

    name: str
    symbol: str
    unit: str = ""
    description: str = ""

    @property
    def math(self) -> str:
        """The symbol as mathtext ('$\\mu$'); '' when there is none."""
        return f"${self.symbol}$" if self.symbol else ""

    @property
    def short(self) -> str:
        """The symbol as mathtext, else the name: for legends."""
        return self.math or self.name

    @property
    def compact(self) -> str:
        """Symbol and unit only ('$\\max|q_{1}|$ [rad]'), for small panels."""
        return f"{self.short} [{self.unit}]" if self.unit else self.short

    @property
    def label(self) -> str:
        """Axis label: 'damping $\\mu$ [1/s]' (description, symbol, unit in brackets)."""
        head = " ".join(p for p in (self.description, self.math) if p) or self.name
        return f"{head} [{self.unit}]" if self.unit else head

    def value(self, value: float) -> str:
        """'$\\mu$ = 0.5 s⁻¹' for titles and legends."""
        unit = _UNIT_POWERS.get(self.unit, self.unit)
        return f"{self.math or self.description or self.name} = {_fmt(value)}" + (f" {unit}" if unit else "")


#: Result columns (the table's schema, not physics), by name or pattern.
RESULT_QUANTITIES: dict[str, Quantity] = {
    "amplitude": Quantity("amplitude", r"\max_i |q_i|", "rad", "limit-cycle amplitude"),
    "growth_rate": Quantity("growth_rate", r"\sigma", "1/s", "envelope growth rate"),
    "linear_abscissa": Quantity("linear_abscissa", r"\max\,\mathrm{Re}\,s", "1/s", "linear spectral abscissa"),
    "rate": Quantity("rate", "", "1/s", "rate"),
    "period": Quantity("period", "T", "s", "period"),
    "escape_time": Quantity("escape_time", r"t_\mathrm{esc}", "s", "escape time"),
    "decay_time": Quantity("decay_time", r"t_\mathrm{dec}", "s", "decay time"),
    "initial_amplitude": Quantity("initial_amplitude", "", "rad", "initial envelope amplitude"),
    "settled_amplitude": Quantity("settled_amplitude", "", "rad", "settled envelope amplitude"),
    "growth_rate_stderr": Quantity("growth_rate_stderr", r"\delta\sigma", "1/s", "growth rate standard error"),
    "late_growth_rate": Quantity("late_growth_rate", r"\sigma_\mathrm{late}", "1/s", "late growth rate"),
    "late_growth_rate_stderr": Quantity("late_growth_rate_stderr", "", "1/s", "late growth rate standard error"),
    "start_amplitude": Quantity("start_amplitude", "", "rad", "starting amplitude"),
    "peak_amplitude": Quantity("peak_amplitude", "", "rad", "peak amplitude"),
    "final_speed": Quantity("final_speed", "", "rad/s", "final speed"),
    "certified": Quantity("certified", "", "", "certified limit cycle"),
    "cycle_period": Quantity("cycle_period", "T_c", "s", "period of the periodic orbit"),
    "cycle_amplitude": Quantity("cycle_amplitude", "", "rad", "amplitude of the periodic orbit"),
    "floquet_max": Quantity("floquet_max", r"|\rho|_\max", "", "largest Floquet multiplier"),
    "envelope_spread": Quantity("envelope_spread", "", "", "settled envelope spread"),
    "envelope_groups": Quantity("envelope_groups", "", "", "envelope groups fitted"),
    "settled_duration": Quantity("settled_duration", "", "s", "settled duration"),
    "crossings": Quantity("crossings", "", "", "zero crossings of q1"),
    "t_end_used": Quantity("t_end_used", r"t_\mathrm{end}", "s", "duration integrated"),
    "dt": Quantity("dt", r"\Delta t", "s", "time step"),
    "label": Quantity("label", "", "", "simulated outcome"),
    "linear_label": Quantity("linear_label", "", "", "linear stability"),
}
_NOT_AXES = set(RESULT_QUANTITIES) | {"point", "model", "inferred"}


def _pattern_quantity(name: str) -> Quantity | None:
    match = re.fullmatch(r"amplitude_q(\d+)", name)
    if match:
        return Quantity(name, rf"\max|q_{{{match[1]}}}|", "rad", "amplitude")
    match = re.fullmatch(r"([qv])(\d+)_0", name)
    if match:
        if match[1] == "q":
            return Quantity(name, rf"q_{{{match[2]}}}(0)", "rad", "initial angle")
        return Quantity(name, rf"\dot q_{{{match[2]}}}(0)", "rad/s", "initial rate")
    match = re.fullmatch(r"([qv])(\d+)", name)
    if match:
        sym = rf"q_{{{match[2]}}}" if match[1] == "q" else rf"\dot q_{{{match[2]}}}"
        return Quantity(name, sym, "rad" if match[1] == "q" else "rad/s", "")
    return None


@dataclass(frozen=True)
class ChartLabels:
    """The chart metadata of one model: its ``parameters`` and ``initial`` names (the
    possible axes, in order), ``coordinates`` (q1..qN), ``quantities`` by name, the
    physical lower bound of each axis (``lower``: name -> (bound, inclusive)), the
    load parameter preferred on x (``load``), and ``model``, its display name."""

    model: str = ""
    parameters: tuple[str, ...] = ()
    initial: tuple[str, ...] = ()
    coordinates: tuple[str, ...] = ()
    quantities: Mapping[str, Quantity] = field(default_factory=dict)
    lower: Mapping[str, tuple[float, bool]] = field(default_factory=dict)
    load: str | None = None

    @property
    def axis_names(self) -> tuple[str, ...]:
        return self.parameters + self.initial

    def quantity(self, name: str) -> Quantity:
        if name in self.quantities:
            return self.quantities[name]
        return RESULT_QUANTITIES.get(name) or _pattern_quantity(name) or Quantity(name, "", "", name.replace("_", " "))

    def label(self, name: str) -> str:
        return self.quantity(name).label

    def value(self, name: str, value: float) -> str:
        return self.quantity(name).value(value)


#: The axis of an ``initial.along`` sweep (study.grid's AMPLITUDE_COLUMN).
AMPLITUDE_QUANTITY = Quantity("amplitude", r"\max_i|q_i(0)|", "rad", "initial amplitude")


def along_labels(labels: ChartLabels) -> ChartLabels:
    """``labels`` with the initial amplitude along a direction as the one initial axis."""
    return replace(labels, initial=("amplitude",), quantities={**labels.quantities, "amplitude": AMPLITUDE_QUANTITY})


def axis_labels(model) -> ChartLabels:
    """The ChartLabels of a model, read from ``model.parameters`` (each ParameterSpec's
    ``name``, ``symbol``, ``unit``, ``description``, ``lower``, ``lower_inclusive``),
    ``model.initial_names`` (q{i}_0 in rad, v{i}_0 in rad/s) and
    ``model.coordinate_names``. Duck-typed: nothing is imported from the models."""
    quantities: dict[str, Quantity] = {}
    lower: dict[str, tuple[float, bool]] = {}
    for spec in model.parameters:
        quantities[spec.name] = Quantity(spec.name, spec.symbol, spec.unit, _short_description(spec.description))
        if spec.lower is not None:
            lower[spec.name] = (float(spec.lower), bool(spec.lower_inclusive))
    for name in model.initial_names:
        quantities[name] = _pattern_quantity(name) or Quantity(name, "", "", name)
    names = tuple(spec.name for spec in model.parameters)
    variant = getattr(model, "variant", "")
    n_links = getattr(model, "n_links", None)
    title = str(getattr(model, "name", "") or getattr(model, "key", ""))
    if title and n_links and title != "ziegler":
        title += f", N = {n_links}"
    return ChartLabels(
        model=f"{title} ({variant})" if variant else title,
        parameters=names,
        initial=tuple(model.initial_names),
        coordinates=tuple(model.coordinate_names),
        quantities=quantities,
        lower=lower,
        load="lam" if "lam" in names else None,
    )


def labels_from_frame(frame: pd.DataFrame) -> ChartLabels:
    """ChartLabels guessed from a table alone (no model): initial names q{i}_0, v{i}_0,
    coordinates from amplitude_q{i}, every other float column not a known result
    column a parameter. Symbols are the names; units only for the initial names."""
    initial = tuple(c for c in frame.columns if re.fullmatch(r"[qv]\d+_0", str(c)))
    initial = tuple(sorted(initial, key=lambda c: (c[0] == "v", int(c[1:-2]))))
    coordinates = tuple(f"q{m[1]}" for c in frame.columns if (m := re.fullmatch(r"amplitude_q(\d+)", str(c)))) or tuple(
        f"q{n[1:-2]}" for n in initial if n[0] == "q"
    )
    parameters = tuple(
        str(c)
        for c in frame.columns
        if c not in _NOT_AXES
        and c not in initial
        and not str(c).startswith("amplitude_")
        and pd.api.types.is_float_dtype(frame[c])
    )
    models = [str(m) for m in pd.unique(frame["model"].dropna())] if "model" in frame else []
    return ChartLabels(
        model=models[0] if len(models) == 1 else "",
        parameters=parameters,
        initial=initial,
        coordinates=coordinates,
        load="lam" if "lam" in parameters else None,
    )


# --------------------------------------------------------------------------- theory as data


@dataclass(frozen=True)
class Curve:
    """A theory line drawn over a chart, as data. ``values`` maps axis (or column)
    names to coordinate arrays of one length: with the chart's two axes, a curve;
    with only one of them, straight lines at each of its values (on a 1-D chart:
    vertical lines at values of its axis); a name the chart does not show, e.g.
    {'lam': ..., 'amplitude_q1': ...} on a lam-q1_0 map, puts the curve in a panel
    of its own below, sharing the x axis. NaNs break the line.

    ``role``: 'boundary', 'reference' (drawn thin, and only when the chart is asked
    for references), 'prediction' or 'case' (markers, ``marker``). ``gid`` defaults
    to the role; ``style`` overrides the role's line properties."""

    values: Mapping[str, Sequence[float] | np.ndarray]
    label: str
    role: str = "boundary"
    gid: str | None = None
    marker: str | None = None
    style: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.role not in ROLE_STYLES:
            raise ValueError(f"role must be one of {', '.join(ROLE_STYLES)}, got {self.role!r}")
        sizes = {np.asarray(v).size for v in self.values.values()}
        if not self.values or len(sizes) != 1:
            raise ValueError(f"a Curve needs arrays of one length, got sizes {sorted(sizes)} for {list(self.values)}")

    def array(self, name: str) -> np.ndarray:
        return np.asarray(self.values[name], dtype=float).ravel()


@dataclass(frozen=True)
class Contour:
    """A field ``z`` (len(ys), len(xs)) over axes ``x`` and ``y`` (names, with
    coordinates ``xs``, ``ys``), drawn as its contour at ``level`` (e.g. the flutter
    boundary lam_cr(x, y) = lam at a fixed lam)."""

    x: str
    y: str
    xs: np.ndarray
    ys: np.ndarray
    z: np.ndarray
    level: float
    label: str
    role: str = "boundary"
    gid: str | None = None


Theory = Sequence[Curve | Contour]


# --------------------------------------------------------------------------- views


def _fmt(value: float) -> str:
    return f"{float(value):.4g}"


def _readable(name: object) -> str:
    return str(name).replace("_", " ")


def _labels(frame: pd.DataFrame, labels: ChartLabels | None) -> ChartLabels:
    return labels if labels is not None else labels_from_frame(frame)


def swept_axes(frame: pd.DataFrame, labels: ChartLabels | None = None) -> list[str]:
    """The axis names (parameters, then initial names) with more than one value."""
    labels = _labels(frame, labels)
    return [n for n in labels.axis_names if n in frame and frame[n].nunique(dropna=True) > 1]


def _close(values: np.ndarray, value: float) -> np.ndarray:
    return np.isclose(values, value, rtol=1e-9, atol=1e-12)


def _models(frame: pd.DataFrame) -> list[str]:
    return [str(m) for m in pd.unique(frame["model"].dropna())] if "model" in frame else []


def select(
    frame: pd.DataFrame,
    keep: Sequence[str],
    at: Mapping[str, float | str] | None = None,
    labels: ChartLabels | None = None,
) -> tuple[pd.DataFrame, list[str]]:
    """The rows of one slice: every swept axis not in ``keep`` at its value in ``at``
    (a grid value; ValueError naming the values otherwise), else at its first value
    with a warning; the first model variant unless ``at['model']`` names one.
    Returns the rows and notes saying what was chosen."""
    labels = _labels(frame, labels)
    at = dict(at or {})
    notes: list[str] = []
    unknown = set(at) - set(labels.axis_names) - {"model"}
    if unknown:
        raise ValueError(f"at: unknown name(s) {sorted(unknown)}; allowed: {', '.join(labels.axis_names)}")
    models = _models(frame)
    if "model" in at:
        if str(at["model"]) not in models:
            raise ValueError(f"at: model {at['model']!r} is not in this table; it has {', '.join(models)}")
        frame = frame[frame["model"].astype(str) == str(at["model"])]
    elif len(models) > 1:
        frame = frame[frame["model"].astype(str) == models[0]]
        notes.append(f"model {models[0]} of {', '.join(models)}")
    for name in labels.axis_names:
        if name in keep or name not in frame:
            continue
        values = np.sort(frame[name].dropna().unique())
        if name in at:
            hit = _close(values, float(at[name]))
            if not hit.any():
                shown = ", ".join(_fmt(v) for v in values[:12]) + (", ..." if values.size > 12 else "")
                raise ValueError(f"at: {name} = {at[name]!r} is not a value of this table; its values: {shown}")
            chosen = values[np.argmax(hit)]
            frame = frame[_close(frame[name].to_numpy(float), chosen)]  # shown with the fixed values
        elif values.size > 1:
            frame = frame[frame[name] == values[0]]
            notes.append(f"{labels.value(name, values[0])} (first of {values.size})")
            warnings.warn(
                f"the chart shows one slice, {name} = {_fmt(values[0])} (the first of {values.size} values);"
                f" choose another with at={{'{name}': ...}}",
                UserWarning,
                stacklevel=3,
            )
    return frame, notes


def _fixed(frame: pd.DataFrame, labels: ChartLabels, exclude: Sequence[str]) -> dict[str, float]:
    return {n: float(frame[n].iloc[0]) for n in labels.axis_names if n in frame and n not in exclude and len(frame)}


def spacing_log(values: np.ndarray) -> bool:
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


def _regular(steps: np.ndarray) -> bool:
    """Equal steps, or (a refined grid) steps that are the largest over powers of two."""
    k = np.log2(steps.max() / steps)
    return bool(np.allclose(k, np.round(k), atol=1e-6))


def cell_edges(values: np.ndarray, log: bool, bound: tuple[float, bool] | None = None) -> np.ndarray:
    """Cell edges around sorted centres: midpoints (of the logs on a log axis). On a
    regular grid (equal steps, or a refinement of them) the outer edges lie half a
    step beyond the end centres; on an irregular one (a ``values:`` list, whose end
    gaps may be wide) at the end centres themselves, so no cell reaches past the
    data. Never below the physical lower ``bound`` (value, inclusive) of the axis."""
    v = np.log(values) if log else np.asarray(values, dtype=float)
    if v.size == 1:
        half = 0.5 if log else 0.1 * (abs(v[0]) or 1.0)
        edges = np.array([v[0] - half, v[0] + half])
    else:
        steps = np.diff(v)
        mid = 0.5 * (v[1:] + v[:-1])
        if _regular(steps):
            edges = np.concatenate([[v[0] - 0.5 * steps[0]], mid, [v[-1] + 0.5 * steps[-1]]])
        else:
            edges = np.concatenate([[v[0]], mid, [v[-1]]])
    edges = np.exp(edges) if log else edges
    if bound is not None and not log:
        edges[0] = max(edges[0], min(bound[0], float(np.asarray(values)[0])))
    return edges


@dataclass(frozen=True)
class Plane:
    """A two-axis slice of a results table: its rows, axes, cell edges and scales,
    the fixed values of every other axis name, and notes on what was selected."""

    frame: pd.DataFrame
    x: str
    y: str
    xv: np.ndarray
    yv: np.ndarray
    xe: np.ndarray
    ye: np.ndarray
    xlog: bool
    ylog: bool
    fixed: dict[str, float]
    notes: list[str]
    labels: ChartLabels

    @property
    def ix(self) -> np.ndarray:
        return np.searchsorted(self.xv, self.frame[self.x].to_numpy(float))

    @property
    def iy(self) -> np.ndarray:
        return np.searchsorted(self.yv, self.frame[self.y].to_numpy(float))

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

    def limits(self, name: str) -> tuple[float, float]:
        return self.xlim if name == self.x else self.ylim

    def is_log(self, name: str) -> bool:
        return self.xlog if name == self.x else self.ylog


def plane(
    frame: pd.DataFrame,
    x: str | None = None,
    y: str | None = None,
    at: Mapping[str, float | str] | None = None,
    labels: ChartLabels | None = None,
) -> Plane:
    """The two-axis view a map draws (default: the load on x and the first other
    swept axis on y; without the load the first two swept). Other swept axes at
    ``at`` (see :func:`select`). The caller computes theory for ``plane.fixed``."""
    labels = _labels(frame, labels)
    swept = swept_axes(frame, labels)
    if len(swept) < 2:
        raise ValueError(f"a map needs two swept axes; this table sweeps {', '.join(swept) or 'none'}")
    for name in (x, y):
        if name is not None and name not in swept:
            raise ValueError(f"axis {name!r} is not swept in this table; swept axes: {', '.join(swept)}")
    load = labels.load if labels.load in swept else None
    if x is None and y is None:
        free = [n for n in swept if n not in (at or {})] or swept
        x = load if load in free else free[0]
        y = next(n for n in free + swept if n != x)
    elif x is None:
        x = load if (load is not None and load != y) else next(n for n in swept if n != y)
    elif y is None:
        y = next(n for n in swept if n != x and n not in (at or {}))
    if x == y:
        raise ValueError(f"x and y must differ, got {x!r} twice")
    sub, notes = select(frame, [x, y], at, labels)
    xv, yv = np.sort(sub[x].unique()), np.sort(sub[y].unique())
    xlog, ylog = spacing_log(xv), spacing_log(yv)
    return Plane(
        frame=sub,
        x=x,
        y=y,
        xv=xv,
        yv=yv,
        xe=cell_edges(xv, xlog, labels.lower.get(x)),
        ye=cell_edges(yv, ylog, labels.lower.get(y)),
        xlog=xlog,
        ylog=ylog,
        fixed=_fixed(sub, labels, [x, y]),
        notes=notes,
        labels=labels,
    )


@dataclass(frozen=True)
class Line:
    """A one-axis slice: its rows sorted along ``axis``, fixed values, notes."""

    frame: pd.DataFrame
    axis: str
    fixed: dict[str, float]
    notes: list[str]
    labels: ChartLabels
    log: bool

    @property
    def values(self) -> np.ndarray:
        return self.frame[self.axis].to_numpy(float)

    @property
    def limits(self) -> tuple[float, float]:
        v = self.values
        return float(np.nanmin(v)), float(np.nanmax(v))


def line(
    frame: pd.DataFrame,
    axis: str | None = None,
    at: Mapping[str, float | str] | None = None,
    labels: ChartLabels | None = None,
) -> Line:
    """The one-axis view a 1-D chart draws (default axis: the load, else the first swept)."""
    labels = _labels(frame, labels)
    swept = swept_axes(frame, labels)
    if axis is None:
        if not swept:
            raise ValueError("a line chart needs a swept axis; this table sweeps none")
        axis = labels.load if labels.load in swept else swept[0]
    if axis not in labels.axis_names:
        raise ValueError(f"axis must be one of {', '.join(labels.axis_names)}, got {axis!r}")
    if axis not in swept:
        raise ValueError(f"axis {axis!r} is not swept in this table; swept axes: {', '.join(swept) or 'none'}")
    sub, notes = select(frame, [axis], at, labels)
    sub = sub.sort_values(axis, kind="stable")
    return Line(sub, axis, _fixed(sub, labels, [axis]), notes, labels, spacing_log(np.unique(sub[axis])))


# --------------------------------------------------------------------------- drawing helpers


def _new_figure(figsize: tuple[float, float] | None) -> Figure:
    return Figure(figsize=figsize or tuple(mpl.rcParams["figure.figsize"]), layout="constrained")


def _narrow(fig: Figure) -> bool:
    return fig.get_figwidth() < NARROW


def _tick_text(value: float, _pos=None) -> str:
    if value == 0:
        return "0"
    if 1e-3 <= abs(value) < 1e5:
        return f"{value:g}"
    exponent = math.floor(math.log10(abs(value)))
    mantissa = value / 10**exponent
    return f"$10^{{{exponent}}}$" if np.isclose(mantissa, 1) else f"${mantissa:g}\\times10^{{{exponent}}}$"


def _plain_log(axis, lo: float, hi: float) -> None:
    """Plain-number ticks on a log axis ('0.5', '2', not '5x10^-1'); minor ticks
    labelled too when the axis spans less than about a decade and a half."""
    axis.set_major_locator(LogLocator(base=10))
    axis.set_major_formatter(FuncFormatter(_tick_text))
    decades = math.log10(hi / lo) if lo > 0 and hi > lo else 0.0
    if decades < 1.6:
        subs = (2.0, 3.0, 5.0) if decades < 1.6 else (2.0, 5.0)
        axis.set_minor_locator(LogLocator(base=10, subs=subs))
        axis.set_minor_formatter(FuncFormatter(_tick_text))
    else:
        axis.set_minor_locator(LogLocator(base=10, subs=np.arange(2, 10)))
        axis.set_minor_formatter(NullFormatter())


def _scale(ax, which: str, log: bool, lo: float, hi: float) -> None:
    getattr(ax, f"set_{which}scale")("log" if log else "linear")
    getattr(ax, f"set_{which}lim")(lo, hi)
    axis = ax.xaxis if which == "x" else ax.yaxis
    if log:
        _plain_log(axis, lo, hi)
    else:
        axis.set_major_locator(MaxNLocator(nbins="auto", steps=[1, 2, 2.5, 5, 10]))


def _frame_axes(ax, p: Plane) -> None:
    _scale(ax, "x", p.xlog, *p.xlim)
    _scale(ax, "y", p.ylog, *p.ylim)
    ax.set_xlabel(p.labels.label(p.x))
    ax.set_ylabel(p.labels.label(p.y))


def _wrap_items(items: list[str], width: int) -> list[str]:
    lines, current = [], ""
    for item in items:
        candidate = f"{current}, {item}" if current else item
        if current and len(_strip_math(candidate)) > width:
            lines.append(current + ",")
            current = item
        else:
            current = candidate
    if current:
        lines.append(current)
    return lines


def _strip_math(text: str) -> str:
    return re.sub(r"\\[a-zA-Z]+|[${}_^]", "", text)


def _group_initial(fixed: dict[str, float], labels: ChartLabels, exclude: Sequence[str]) -> list[str]:
    """Initial values, one item per kind when all coordinates share a value ('$q_i(0)$ = 0.01 rad')."""
    items: list[str] = []
    for kind, symbol, unit in (("q", "q_i(0)", "rad"), ("v", r"\dot q_i(0)", "rad/s")):
        names = [n for n in labels.initial if n.startswith(kind) and n in fixed]
        shown = [n for n in names if n not in exclude]
        if not shown:
            continue
        values = {fixed[n] for n in shown}
        if len(names) > 2 and len(shown) == len(names) and len(values) == 1:
            items.append(Quantity("", symbol, unit).value(values.pop()))
        else:
            items.extend(labels.value(n, fixed[n]) for n in shown)
    return items


def _title(ax, kind: str, labels: ChartLabels, fixed: dict[str, float], axes: Sequence[str], notes: list[str]) -> None:
    fig = ax.get_figure()
    size = mpl.rcParams["axes.titlesize"]
    points = mpl.font_manager.FontProperties(size=size).get_size_in_points()
    width = max(30, int(ax.get_position().width * fig.get_figwidth() * 72 / (0.52 * points)))
    head = f"{kind}: {labels.model}" if labels.model else kind
    lines = [head]
    params = [labels.value(n, fixed[n]) for n in labels.parameters if n in fixed and n not in axes]
    if params:
        lines += _wrap_items(params, width)
    initial = _group_initial(fixed, labels, axes)
    if initial:
        lines += _wrap_items(initial, width)
    if notes:
        lines += textwrap.wrap("slice at " + "; ".join(notes), width)
    ax.set_title("\n".join(lines), loc="left")


def _legend(ax, handles: list, below: bool = False, more=(), **kwargs) -> None:
    """The legend of ``ax`` (its handles after ``handles``, then those of the axes in
    ``more``), never over the data: beside the axes, or, on a narrow figure or when
    ``below`` (a colour bar takes the side), as a figure legend under everything."""
    fig = ax.get_figure()
    for source in (ax, *more):
        handles = handles + [h for h in source.get_legend_handles_labels()[0] if h not in handles]
    if not handles:
        return
    if below or _narrow(fig):
        ncols = 2 if _narrow(fig) else 3
        fig.legend(handles=handles, loc="outside lower center", ncols=ncols, **kwargs)
    else:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, **kwargs)


def _label_order(labels: pd.Series) -> list[str]:
    """Known labels in display order, then any others the column's categories name."""
    categories = list(labels.cat.categories) if isinstance(labels.dtype, pd.CategoricalDtype) else []
    present = {str(v) for v in labels.dropna().unique()}
    known = [n for n in LABEL_COLOURS if n in present or n in map(str, categories)]
    others = [str(c) for c in categories if str(c) not in LABEL_COLOURS]
    others += sorted(present - set(known) - set(others))
    return known + others


def _colour_of(name: str, order: list[str]) -> str:
    if name in LABEL_COLOURS:
        return LABEL_COLOURS[name]
    extras = [n for n in order if n not in LABEL_COLOURS]
    return EXTRA_COLOURS[extras.index(name) % len(EXTRA_COLOURS)] if name in extras else "#000000"


def _tint(colour: str, amount: float = 0.6) -> tuple[float, float, float]:
    r, g, b = to_rgb(colour)
    return (r + (1 - r) * amount, g + (1 - g) * amount, b + (1 - b) * amount)


def label_patch(name: str, order: list[str] | None = None, tint: float = 0.0) -> Patch:
    """Legend entry of a label: its colour and hatch, readable name ('limit cycle')."""
    colour = _colour_of(name, order or [name])
    return Patch(
        facecolor=_tint(colour, tint) if tint else colour,
        edgecolor="0.3",
        hatch=LABEL_HATCHES.get(name),
        label=_readable(name),
    )


def _cells(ax, p: Plane, mask: np.ndarray, hatch: str, gid: str, colour=(0, 0, 0, 0.45)) -> bool:
    if not mask.any():
        return False
    ix, iy = p.ix[mask], p.iy[mask]
    rects = [
        Rectangle((p.xe[i], p.ye[j]), p.xe[i + 1] - p.xe[i], p.ye[j + 1] - p.ye[j]) for i, j in zip(ix, iy, strict=True)
    ]
    ax.add_collection(
        PatchCollection(rects, facecolor="none", edgecolor=colour, linewidth=0, hatch=hatch, gid=gid, zorder=3)
    )
    return True


def _hatch_labels(ax, p: Plane, column: str) -> None:
    values = p.frame[column].astype(str).to_numpy()
    for name, hatch in LABEL_HATCHES.items():
        _cells(ax, p, values == name, hatch, f"hatch-{name}")


def _inferred(ax, p: Plane) -> list[Patch]:
    if "inferred" not in p.frame:
        return []
    if _cells(ax, p, p.frame["inferred"].to_numpy(dtype=bool), INFERRED_HATCH, "inferred", (0, 0, 0, 0.55)):
        return [Patch(facecolor="white", edgecolor="0.4", hatch=INFERRED_HATCH, label="inferred (refinement)")]
    return []


#: Line widths of the roles relative to rcParams['lines.linewidth'], marker sizes to
#: rcParams['lines.markersize'] (so the paper style thins them all).
ROLE_WIDTHS = {"boundary": 1.15, "reference": 0.6, "prediction": 0.95}


def _role_style(role: str) -> dict:
    style = dict(ROLE_STYLES[role])
    if role in ROLE_WIDTHS:
        width = ROLE_WIDTHS[role] * mpl.rcParams["lines.linewidth"]
        style["linewidth"] = width
        if "path_effects" in style:
            style["path_effects"] = [Stroke(linewidth=width + 1.2, foreground="white", alpha=0.6), Normal()]
    return style


def _line_style(item: Curve, index: int) -> dict:
    style = _role_style(item.role)
    if item.role == "reference":
        style["linestyle"] = REFERENCE_DASHES[index % len(REFERENCE_DASHES)]
    if item.role == "case":
        style["marker"] = item.marker or MARKERS[index % len(MARKERS)]
        size = mpl.rcParams["lines.markersize"]
        style["markersize"] = 2.0 * size if style["marker"] == "*" else 1.35 * size
        style["markeredgewidth"] = 0.2 * size
    style.update(item.style)
    return style


def _area(scale: float = 1.0) -> float:
    """Scatter marker area (points²) from rcParams['lines.markersize']."""
    return (0.9 * scale * mpl.rcParams["lines.markersize"]) ** 2


def _in_range(values: np.ndarray, limits: tuple[float, float]) -> np.ndarray:
    lo, hi = min(limits), max(limits)
    return (values >= lo) & (values <= hi)


def _draw_theory(
    ax, items: Theory, x: str, y: str | None, limits: dict[str, tuple[float, float]], references: bool
) -> list[Curve]:
    """Draw the items that live in the axes (x, y) of ``ax``; return the curves that
    name x and another quantity (for a panel of their own)."""
    leftover: list[Curve] = []
    counts: dict[str, int] = {}
    for item in items:
        if item.role == "reference" and not references:
            continue
        index = counts.get(item.role, 0)
        if isinstance(item, Contour):
            if {item.x, item.y} != {x, y}:
                continue
            z = np.asarray(item.z, float)
            xs, ys = (item.xs, item.ys) if item.x == x else (item.ys, item.xs)
            z = z if item.x == x else z.T
            finite = z[np.isfinite(z)]
            if finite.size and finite.min() < item.level < finite.max():
                style = {k: v for k, v in _role_style(item.role).items() if k not in ("path_effects", "zorder")}
                ax.contour(
                    xs,
                    ys,
                    np.ma.masked_invalid(z),
                    levels=[item.level],
                    colors=[style.pop("color", "black")],
                    linewidths=[style.pop("linewidth", 1.5)],
                    zorder=5,
                ).set_gid(item.gid or item.role)
                ax.plot([], [], label=item.label, **_role_style(item.role))
                counts[item.role] = index + 1
            continue
        names = set(item.values)
        style = _line_style(item, index)
        gid = item.gid or item.role
        if y is not None and names >= {x, y}:
            xs, ys = item.array(x), item.array(y)
            if item.role == "case":
                keep = _in_range(xs, limits[x]) & _in_range(ys, limits[y])
                if not keep.any():
                    continue
                xs, ys = xs[keep], ys[keep]
            if not (np.isfinite(xs) & np.isfinite(ys)).any():
                continue  # nothing to draw: no legend entry either
            ax.plot(xs, ys, gid=gid, label=item.label, **style)
        elif names == {x} or (y is not None and names == {y}):
            name = x if names == {x} else y
            values = item.array(name)
            values = values[np.isfinite(values) & _in_range(values, limits[name])]
            label = item.label
            for value in values:
                (ax.axvline if name == x else ax.axhline)(
                    value, gid=gid, label=label, **{k: v for k, v in style.items() if "marker" not in k}
                )
                label = "_nolegend_"
            if not values.size:
                continue
        elif x in names and len(names) == 2:
            leftover.append(item)
            continue
        else:
            continue
        counts[item.role] = index + 1
    return leftover


# --------------------------------------------------------------------------- maps


def _category_mesh(ax, p: Plane, column: str) -> list[Patch]:
    order = _label_order(p.frame[column])
    lookup = {name: float(i) for i, name in enumerate(order)}
    codes = np.array([lookup.get(str(v), np.nan) if pd.notna(v) else np.nan for v in p.frame[column]], dtype=float)
    cmap = ListedColormap([_colour_of(name, order) for name in order] or ["white"])
    norm = BoundaryNorm(np.arange(len(order) + 1) - 0.5, max(len(order), 1))
    ax.pcolormesh(
        p.xe, p.ye, p.grid(codes), cmap=cmap, norm=norm, shading="flat", edgecolors="face", linewidth=0.25, gid="labels"
    )
    _hatch_labels(ax, p, column)
    return [label_patch(name, order) for i, name in enumerate(order) if np.any(codes == i)]


def _panel_curves(p: Plane, theory: Theory) -> list[Curve]:
    """Theory curves of x against a quantity that is not y: they get a panel below."""
    return [
        c for c in theory if isinstance(c, Curve) and p.x in c.values and p.y not in c.values and len(c.values) == 2
    ]


def _map_axes(fig: Figure, p: Plane, theory: Theory):
    """The map's axes, and a panel under it (sharing x) when the theory has curves of
    x against another quantity (e.g. the Hopf cycle amplitude on a lam-q1(0) map)."""
    if not _panel_curves(p, theory):
        return fig.add_subplot(), None
    ax, panel = fig.subplots(2, 1, sharex=True, height_ratios=(3.0, 1.3))
    return ax, panel


def _draw_panel(panel, p: Plane, curves: list[Curve]) -> None:
    """Theory curves of x against another quantity, with the measured values of that
    quantity on the limit-cycle rows when the table has the column."""
    names = []
    for i, item in enumerate(curves):
        name = next(n for n in item.values if n != p.x)
        names.append(name)
        panel.plot(
            item.array(p.x), item.array(name), gid=item.gid or item.role, label=item.label, **_line_style(item, i)
        )
        if name in p.frame and "label" in p.frame:
            rows = p.frame[p.frame["label"].astype(str) == "limit_cycle"]
            if len(rows):
                panel.scatter(
                    rows[p.x],
                    rows[name],
                    s=_area(0.65),
                    marker=MARKERS[i % len(MARKERS)],
                    color=LABEL_COLOURS["limit_cycle"],
                    edgecolors="black",
                    linewidths=0.4,
                    gid=f"measured-{name}",
                    label=f"measured {p.labels.quantity(name).short}",
                    zorder=5,
                )
    unique = list(dict.fromkeys(names))
    panel.set_ylabel(p.labels.quantity(unique[0]).compact if len(unique) == 1 else "amplitude [rad]")
    panel.grid(alpha=0.3)
    panel.set_ylim(bottom=0)
    if not _narrow(panel.get_figure()):
        _legend(panel, [])


def _finish_map(
    fig: Figure, ax, panel, p: Plane, kind: str, patches: list, theory: Theory, references: bool, below: bool = False
) -> Figure:
    limits = {p.x: p.xlim, p.y: p.ylim}
    leftover = _draw_theory(ax, theory, p.x, p.y, limits, references)
    _frame_axes(ax, p)
    _legend(ax, patches, below=below and panel is None, more=(panel,) if panel is not None and _narrow(fig) else ())
    if panel is not None:
        _draw_panel(panel, p, leftover)
        panel.set_xlabel(ax.get_xlabel())
        ax.set_xlabel("")
        fig.align_ylabels([ax, panel])
    _title(ax, kind, p.labels, p.fixed, [p.x, p.y], p.notes)
    return fig


def stability_map(
    frame: pd.DataFrame,
    x: str | None = None,
    y: str | None = None,
    *,
    at: Mapping[str, float | str] | None = None,
    labels: ChartLabels | None = None,
    theory: Theory = (),
    references: bool = True,
    column: str = "label",
    figsize: tuple[float, float] | None = None,
) -> Figure:
    """The label of every grid cell over two swept axes (see :func:`plane`), one
    Okabe-Ito colour per label plus hatching for flutter, dots over inferred cells,
    and the ``theory`` items (references only if ``references``). ``column``: another
    categorical column, e.g. 'linear_label'."""
    p = plane(frame, x, y, at, labels)
    fig = _new_figure(figsize)
    ax, panel = _map_axes(fig, p, theory)
    patches = _category_mesh(ax, p, column)
    patches += _inferred(ax, p)
    kind = (
        "Stability map"
        if column == "label"
        else (p.labels.quantity(column).description or _readable(column)).capitalize()
    )
    return _finish_map(fig, ax, panel, p, kind, patches, theory, references)


def _value_norm(values: np.ndarray, log: bool | None):
    finite = values[np.isfinite(values)]
    if not finite.size:
        return Normalize(0.0, 1.0), "viridis"
    lo, hi = float(finite.min()), float(finite.max())
    if lo < 0 < hi:
        return TwoSlopeNorm(0.0, lo, hi), "RdBu_r"
    if log or (log is None and lo > 0 and hi / lo > 100):
        return LogNorm(lo, hi), "viridis"
    return Normalize(lo, hi if hi > lo else lo + max(abs(lo), 1.0) * 1e-9), "viridis"


def value_map(
    frame: pd.DataFrame,
    column: str,
    x: str | None = None,
    y: str | None = None,
    *,
    at: Mapping[str, float | str] | None = None,
    labels: ChartLabels | None = None,
    theory: Theory = (),
    references: bool = False,
    log: bool | None = None,
    figsize: tuple[float, float] | None = None,
) -> Figure:
    """Any column over two swept axes: a categorical column as a label map
    (:func:`stability_map`), a numeric one as colours (diverging about 0 when it takes
    both signs, log when positive over more than two decades or ``log``)."""
    if column not in frame:
        raise ValueError(f"no column {column!r} in this table; columns: {', '.join(map(str, frame.columns))}")
    series = frame[column]
    if not pd.api.types.is_numeric_dtype(series) or pd.api.types.is_bool_dtype(series):
        return stability_map(
            frame, x, y, at=at, labels=labels, theory=theory, references=references, column=column, figsize=figsize
        )
    p = plane(frame, x, y, at, labels)
    fig = _new_figure(figsize)
    ax, panel = _map_axes(fig, p, theory)
    values = p.frame[column].to_numpy(float)
    norm, cmap = _value_norm(values, log)
    cmap = mpl.colormaps[cmap].with_extremes(bad=MASKED_COLOUR)
    mesh = ax.pcolormesh(
        p.xe,
        p.ye,
        p.grid(values),
        cmap=cmap,
        norm=norm,
        shading="flat",
        edgecolors="face",
        linewidth=0.25,
        gid="values",
    )
    quantity = p.labels.quantity(column)
    fig.colorbar(mesh, ax=ax, label=quantity.compact if _narrow(fig) else quantity.label, location="right")
    patches = _inferred(ax, p)
    if np.isnan(values).any():
        patches.insert(0, Patch(facecolor=MASKED_COLOUR, edgecolor="0.3", label="no value (NaN)"))
    kind = p.labels.quantity(column).description.capitalize() or column
    return _finish_map(fig, ax, panel, p, kind, patches, theory, references, below=True)


def amplitude_columns(frame: pd.DataFrame, labels: ChartLabels | None = None) -> list[str]:
    """The per-coordinate amplitude columns amplitude_q1..amplitude_qN in the table."""
    labels = _labels(frame, labels)
    named = [f"amplitude_{q}" for q in labels.coordinates if f"amplitude_{q}" in frame]
    found = sorted((c for c in frame.columns if re.fullmatch(r"amplitude_q\d+", str(c))), key=lambda c: int(c[11:]))
    return named or found


def amplitude_values(frame: pd.DataFrame, coordinate: str | None = None, labels: ChartLabels | None = None):
    """(values per row, quantity name): the max over amplitude_q1..qN, or the column of
    ``coordinate`` ('q2' or 'amplitude_q2')."""
    columns = amplitude_columns(frame, labels)
    if not columns:
        raise ValueError("this table has no amplitude_q<i> columns")
    if coordinate is None or coordinate == "max":
        stacked = np.column_stack([frame[c].to_numpy(float) for c in columns])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN row stays NaN
            return (np.nanmax(stacked, axis=1) if len(frame) else np.empty(0)), "amplitude"
    name = coordinate if coordinate.startswith("amplitude_") else f"amplitude_{coordinate}"
    if name not in frame:
        raise ValueError(f"no amplitude column {name!r}; the table has {', '.join(columns)}")
    return frame[name].to_numpy(float), name


def amplitude_map(
    frame: pd.DataFrame,
    x: str | None = None,
    y: str | None = None,
    *,
    at: Mapping[str, float | str] | None = None,
    labels: ChartLabels | None = None,
    theory: Theory = (),
    references: bool = False,
    coordinate: str | None = None,
    figsize: tuple[float, float] | None = None,
) -> Figure:
    """Limit-cycle amplitude (rad) over two swept axes on the cells labelled limit
    cycle: the max over amplitude_q1..qN, or one ``coordinate`` ('q2'). Other cells
    keep their label, in a light tint (flutter hatched), so stable, flutter and
    neutral stay apart; with the ``theory`` items."""
    p = plane(frame, x, y, at, labels)
    fig = _new_figure(figsize)
    ax, panel = _map_axes(fig, p, theory)
    sub = p.frame
    amplitude, name = amplitude_values(sub, coordinate, p.labels)
    labels_col = sub["label"].astype(str).to_numpy()
    cycle = labels_col == "limit_cycle"
    order = [n for n in _label_order(sub["label"]) if n != "limit_cycle"]
    lookup = {n: float(i) for i, n in enumerate(order)}
    codes = np.array([lookup.get(v, np.nan) if not c else np.nan for v, c in zip(labels_col, cycle, strict=True)])
    if order:
        ax.pcolormesh(
            p.xe,
            p.ye,
            p.grid(codes),
            cmap=ListedColormap([_tint(_colour_of(n, order)) for n in order]),
            norm=BoundaryNorm(np.arange(len(order) + 1) - 0.5, len(order)),
            shading="flat",
            edgecolors="face",
            linewidth=0.25,
            gid="other_labels",
        )
    _hatch_labels(ax, p, "label")
    values = np.where(cycle & np.isfinite(amplitude), amplitude, np.nan)
    norm, _ = _value_norm(np.abs(values), None)
    mesh = ax.pcolormesh(
        p.xe,
        p.ye,
        p.grid(values),
        cmap="viridis",
        norm=norm,
        shading="flat",
        edgecolors="face",
        linewidth=0.25,
        gid="amplitude",
    )
    quantity = p.labels.quantity(name)
    label = quantity.label if name != "amplitude" else f"limit-cycle amplitude {quantity.short} [rad]"
    fig.colorbar(mesh, ax=ax, label=quantity.compact if _narrow(fig) else label, location="right")
    patches = [label_patch(n, order, tint=0.6) for i, n in enumerate(order) if np.any(codes == i)]
    patches += _inferred(ax, p)
    title = "Limit-cycle amplitude" + ("" if np.isfinite(values).any() else " (no limit cycles in this plane)")
    return _finish_map(fig, ax, panel, p, title, patches, theory, references, below=True)


# --------------------------------------------------------------------------- 1-D charts


def _line_axes(fig: Figure, ax, view: Line, theory: Theory, ycol: str | None, ylimits) -> None:
    limits = {view.axis: view.limits}
    if ycol is not None:
        limits[ycol] = ylimits
    for item in theory:
        if isinstance(item, Curve) and view.axis in item.values:
            names = set(item.values)
            if names == {view.axis}:
                _draw_theory(ax, [item], view.axis, None, limits, True)
            elif ycol is not None and len(names) == 2:
                other = next(n for n in names if n != view.axis)
                if other == ycol or (ycol == "amplitude" and other.startswith("amplitude")):
                    ax.plot(
                        item.array(view.axis),
                        item.array(other),
                        gid=item.gid or item.role,
                        label=item.label,
                        **_line_style(item, 0),
                    )
    if view.log:
        ax.set_xscale("log")
        _plain_log(ax.xaxis, *view.limits)
    ax.set_xlabel(view.labels.label(view.axis))
    ax.grid(alpha=0.3)


def _point_colours(labels: pd.Series) -> tuple[list, list]:
    order = _label_order(labels)
    face, edge = [], []
    for value in labels.astype(str):
        colour = _colour_of(value, order)
        hollow = value in LABEL_HATCHES  # the second cue on points: hollow markers
        face.append("white" if hollow else colour)
        edge.append(colour if hollow else "black")
    return face, edge


def _label_handles(labels: pd.Series) -> list[Line2D]:
    order = _label_order(labels)
    present = {str(v) for v in labels.dropna()}
    handles = []
    for name in order:
        if name not in present:
            continue
        colour = _colour_of(name, order)
        hollow = name in LABEL_HATCHES
        handles.append(
            Line2D(
                [],
                [],
                linestyle="none",
                marker="o",
                markersize=1.15 * mpl.rcParams["lines.markersize"],
                label=_readable(name),
                markerfacecolor="white" if hollow else colour,
                markeredgecolor=colour if hollow else "black",
                markeredgewidth=1.6 if hollow else 0.8,
            )
        )
    return handles


def bifurcation_chart(
    frame: pd.DataFrame,
    axis: str | None = None,
    *,
    at: Mapping[str, float | str] | None = None,
    labels: ChartLabels | None = None,
    theory: Theory = (),
    coordinates: Sequence[str] | None = None,
    log_y: bool = False,
    figsize: tuple[float, float] | None = None,
) -> Figure:
    """Amplitudes against one swept axis (other swept axes at ``at``), points coloured
    by label (flutter hollow), one marker per coordinate: every coordinate up to four,
    else the max over them; ``coordinates`` chooses ('q1', 'q3' or 'max'). Theory:
    straight lines on the axis (the flutter load) and curves {axis, amplitude_q<i>}
    (the Hopf prediction), drawn for the shown coordinates."""
    view = line(frame, axis, at, labels)
    sub = view.frame
    columns = amplitude_columns(sub, view.labels)
    if coordinates is None:
        chosen = [c[10:] for c in columns] if len(columns) <= 4 else ["max"]
    else:
        chosen = list(coordinates)
    fig = _new_figure(figsize)
    ax = fig.add_subplot()
    xs = view.values
    face, edge = _point_colours(sub["label"])
    face, edge = np.array(face, dtype=object), np.array(edge, dtype=object)
    markers = []
    shown_columns = []
    for i, coordinate in enumerate(chosen):
        amp, name = amplitude_values(sub, None if coordinate == "max" else coordinate, view.labels)
        ok = np.isfinite(amp)
        marker = MARKERS[i % len(MARKERS)]
        ax.scatter(
            xs[ok],
            amp[ok],
            c=list(face[ok]),
            edgecolors=list(edge[ok]),
            marker=marker,
            s=_area(),
            linewidths=0.7,
            gid=f"measured-{coordinate}",
            zorder=5,
        )
        symbol = view.labels.quantity(name).short
        markers.append(
            Line2D(
                [],
                [],
                linestyle="none",
                marker=marker,
                markerfacecolor="white",
                markeredgecolor="black",
                label=f"measured {symbol}",
            )
        )
        shown_columns.append(name)
    shown = [
        c
        for c in theory
        if not (isinstance(c, Curve) and len(c.values) == 2 and not set(c.values) & set(shown_columns))
    ]
    _line_axes(fig, ax, view, shown, "amplitude", (0.0, np.inf))
    if log_y:
        ax.set_yscale("log")
    ax.set_ylabel(view.labels.label(shown_columns[0]) if len(shown_columns) == 1 else "amplitude [rad]")
    _legend(ax, _label_handles(sub["label"]) + markers)
    _title(ax, "Bifurcation chart", view.labels, view.fixed, [view.axis], view.notes)
    return fig


def line_chart(
    frame: pd.DataFrame,
    column: str,
    axis: str | None = None,
    *,
    at: Mapping[str, float | str] | None = None,
    labels: ChartLabels | None = None,
    theory: Theory = (),
    figsize: tuple[float, float] | None = None,
) -> Figure:
    """Any numeric column against one swept axis, points coloured by label."""
    if column not in frame:
        raise ValueError(f"no column {column!r} in this table; columns: {', '.join(map(str, frame.columns))}")
    view = line(frame, axis, at, labels)
    fig = _new_figure(figsize)
    ax = fig.add_subplot()
    values = view.frame[column].to_numpy(float)
    ok = np.isfinite(values)
    face, edge = _point_colours(view.frame["label"])
    ax.scatter(
        view.values[ok],
        values[ok],
        c=list(np.array(face, dtype=object)[ok]),
        edgecolors=list(np.array(edge, dtype=object)[ok]),
        s=_area(),
        linewidths=0.7,
        gid=f"measured-{column}",
        zorder=5,
    )
    _line_axes(fig, ax, view, theory, column, (-np.inf, np.inf))
    ax.set_ylabel(view.labels.label(column))
    _legend(ax, _label_handles(view.frame["label"]))
    _title(
        ax,
        view.labels.quantity(column).description.capitalize() or column,
        view.labels,
        view.fixed,
        [view.axis],
        view.notes,
    )
    return fig


def growth_rate_chart(
    frame: pd.DataFrame,
    axis: str | None = None,
    *,
    at: Mapping[str, float | str] | None = None,
    labels: ChartLabels | None = None,
    theory: Theory = (),
    figsize: tuple[float, float] | None = None,
) -> Figure:
    """Measured envelope growth rate (points coloured by label) and the table's linear
    spectral abscissa (line) against one swept axis: the linear check."""
    view = line(frame, axis, at, labels)
    sub = view.frame
    fig = _new_figure(figsize)
    ax = fig.add_subplot()
    xs = view.values
    rate = sub["growth_rate"].to_numpy(float)
    ok = np.isfinite(rate)
    ax.axhline(0.0, color="0.6", linewidth=0.8, zorder=1)
    if "linear_abscissa" in sub:
        ax.plot(
            xs,
            sub["linear_abscissa"].to_numpy(float),
            color="black",
            linewidth=1.2,
            marker="x",
            markersize=0.65 * mpl.rcParams["lines.markersize"],
            gid="linear_abscissa",
            label="linear spectral abscissa",
            zorder=3,
        )
    face, edge = _point_colours(sub["label"])
    ax.scatter(
        xs[ok],
        rate[ok],
        c=list(np.array(face, dtype=object)[ok]),
        edgecolors=list(np.array(edge, dtype=object)[ok]),
        marker="o",
        s=_area(),
        linewidths=0.7,
        gid="measured-growth_rate",
        zorder=5,
    )
    _line_axes(fig, ax, view, theory, "growth_rate", (-np.inf, np.inf))
    ax.set_ylabel(view.labels.label("rate"))
    measured = Line2D(
        [],
        [],
        linestyle="none",
        marker="o",
        markerfacecolor="white",
        markeredgecolor="black",
        label="measured growth rate",
    )
    _legend(ax, _label_handles(sub["label"]) + [measured])
    _title(ax, "Growth rate vs linear theory", view.labels, view.fixed, [view.axis], view.notes)
    return fig


def damping_distribution_chart(
    ratio: np.ndarray,
    lam_0: np.ndarray,
    lam_undamped: float,
    curves: Mapping[float, np.ndarray] | None = None,
    *,
    ratio_name: str = "beta",
    curve_name: str = "mu",
    load_name: str = "lam",
    labels: ChartLabels | None = None,
    figsize: tuple[float, float] | None = None,
) -> Figure:
    """The vanishing-damping limit of the load, lam_0(ratio), on a log ratio axis
    against the undamped load (horizontal line), shaded where damping destabilises
    (lam_0 < undamped) or stabilises; optional finite-damping boundaries keyed by the
    value of ``curve_name`` (drawn over lam_0, dashed, so none hides under it)."""
    ratio = np.asarray(ratio, dtype=float)
    lam_0 = np.asarray(lam_0, dtype=float)
    if ratio.ndim != 1 or ratio.shape != lam_0.shape or ratio.size < 2:
        raise ValueError(
            f"{ratio_name} and lam_0 must be 1-d arrays of one length >= 2, got {ratio.shape} and {lam_0.shape}"
        )
    if np.any(ratio <= 0):
        raise ValueError(f"{ratio_name} must be positive for a log axis")
    labels = labels or ChartLabels()
    rq, lq, cq = labels.quantity(ratio_name), labels.quantity(load_name), labels.quantity(curve_name)
    order = np.argsort(ratio)
    ratio, lam_0 = ratio[order], lam_0[order]
    undamped = float(lam_undamped)
    fig = _new_figure(figsize)
    ax = fig.add_subplot()
    ax.set_xscale("log")
    lam0_symbol = f"{lq.short}$_0$"
    for where, colour, gid, label in (
        (lam_0 < undamped, LABEL_COLOURS["flutter"], "destabilising", "damping destabilises"),
        (lam_0 > undamped, LABEL_COLOURS["stable"], "stabilising", "damping stabilises"),
    ):
        if where.any():
            ax.fill_between(
                ratio,
                lam_0,
                undamped,
                where=where,
                interpolate=True,
                color=colour,
                alpha=0.2,
                linewidth=0,
                gid=gid,
                label=label,
            )
    ax.axhline(
        undamped,
        color="black",
        linewidth=1.0,
        linestyle=REFERENCE_DASHES[0],
        gid="undamped_load",
        label=f"undamped {lq.short} = {undamped:.4g}",
    )
    ax.plot(
        ratio,
        lam_0,
        color="0.6",
        linewidth=3.0,
        gid="vanishing_damping_limit",
        zorder=3,
        label=f"vanishing-damping limit {lam0_symbol}({rq.short})",
    )
    everything = [lam_0, np.array([undamped])]
    finite = np.concatenate([e[np.isfinite(e)] for e in everything])
    for i, (value, curve) in enumerate(sorted((curves or {}).items())):
        curve = np.asarray(curve, dtype=float)
        if curve.shape != order.shape:
            raise ValueError(f"curves[{value!r}] has shape {curve.shape}, {ratio_name} has {order.shape}")
        ax.plot(
            ratio,
            curve[order],
            linewidth=1.4,
            color=CURVE_COLOURS[i % len(CURVE_COLOURS)],
            linestyle=REFERENCE_DASHES[(i + 1) % len(REFERENCE_DASHES)],
            zorder=4,
            gid="finite_damping_boundary",
            label=f"flutter boundary at {cq.value(value)}",
        )
    # Fitted to the chart's subject (lam_0 and the undamped load): a finite-damping
    # boundary may leave through the top rather than squash the rest.
    if finite.size:
        span = float(finite.max() - finite.min()) or 1.0
        ax.set_ylim(finite.min() - 0.08 * span, finite.max() + 0.08 * span)
    ax.set_xlim(ratio[0], ratio[-1])
    _plain_log(ax.xaxis, ratio[0], ratio[-1])
    ax.set_xlabel(rq.label)
    ax.set_ylabel(f"flutter load {lq.short}")
    ax.grid(alpha=0.3)
    _legend(ax, [])
    head = f"Damping distribution: {labels.model}" if labels.model else "Damping distribution"
    ax.set_title(f"{head}\nvanishing-damping load {lam0_symbol}({rq.short}) vs the undamped load", loc="left")
    return fig


def convergence_chart(
    n: Sequence[float],
    series: Mapping[str, Sequence[float | None]],
    limits: Mapping[str, tuple[float, float]] | None = None,
    *,
    x_label: str = "links N",
    y_label: str = "critical load",
    title: str = "",
    figsize: tuple[float, float] | None = None,
) -> Figure:
    """Values against a discretisation number on a log axis (e.g. the chain's loads
    against its number of links): one marked line per entry of ``series`` (None or
    NaN where a value does not exist), and per entry of ``limits`` (same keys) a
    dashed horizontal line at its extrapolated limit with its error band."""
    n = np.asarray(n, dtype=float)
    if n.ndim != 1 or n.size < 2 or np.any(n <= 0):
        raise ValueError(f"n must be a 1-d array of at least two positive numbers, got {n!r}")
    fig = _new_figure(figsize)
    ax = fig.add_subplot()
    ax.set_xscale("log")
    for i, (label, values) in enumerate(series.items()):
        y = np.array([np.nan if v is None else float(v) for v in values])
        if y.shape != n.shape:
            raise ValueError(f"series {label!r} has {y.size} values for {n.size} points")
        colour = CURVE_COLOURS[i % len(CURVE_COLOURS)]
        ax.plot(n, y, marker=MARKERS[i % len(MARKERS)], color=colour, linewidth=1.2, label=label, zorder=3)
        if limits and label in limits:
            value, error = limits[label]
            ax.axhline(value, color=colour, linewidth=0.9, linestyle=REFERENCE_DASHES[0], zorder=2,
                       label=f"{label}: limit {value:.4g} ± {error:.1g}")  # fmt: skip
            ax.axhspan(value - error, value + error, color=colour, alpha=0.15, linewidth=0)
    _plain_log(ax.xaxis, float(n.min()), float(n.max()))
    ax.set_xlim(n.min() / 1.15, n.max() * 1.15)
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize="small", framealpha=0.9)  # the curves rise to the upper left
    if title:
        ax.set_title(title, loc="left")
    return fig


# --------------------------------------------------------------------------- saving


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: What every figure this package saves says it was made by (PNG's Software text, the
#: Creator of SVG and PDF): how ``study.figure_files`` tells our earlier figures, which
#: a command may replace, from anyone else's (matplotlib's own signature would not).
FIGURE_CREATOR = "pipeline, follower-force stability maps"  # no parentheses: PDF strings escape them
#: The metadata key that carries FIGURE_CREATOR, per format.
CREATOR_KEYS = {"png": "Software", "svg": "Creator", "pdf": "Creator"}


def figure_metadata(fmt: str) -> dict[str, str]:
    """The ``savefig(metadata=...)`` of a figure in format ``fmt`` (png, svg, pdf)."""
    return {CREATOR_KEYS[fmt]: FIGURE_CREATOR}


def save_figure(fig: Figure, path: str | os.PathLike, fmt: str | None = None, dpi: float | None = None) -> Path:
    """Write ``fig`` as PNG, SVG or PDF (``fmt``, else the suffix of ``path``) at
    ``dpi`` (default: the active style's savefig.dpi, else SAVE_DPI), atomically: to
    a temporary sibling, then os.replace. Creates parent directories; a path without
    suffix gets ``.fmt``. Returns the written path."""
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
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        handle, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as err:  # the figure's own name in the message, not its temporary's
        raise OSError(err.errno, err.strerror, str(path)) from None
    os.close(handle)
    tmp = Path(name)
    try:
        fig.savefig(tmp, format=chosen, dpi=dpi if dpi is not None else style_dpi(), metadata=figure_metadata(chosen))
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file ordinary permissions
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
