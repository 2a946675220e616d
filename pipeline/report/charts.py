"""Write the charts of a results file (``python -m pipeline plot``): get the model back
from the file, compute the linear and Hopf theory the charts show, and hand both to
``pipeline.report.plots``, which only draws.

The theory is computed finely from ``pipeline.analysis`` (never read off the
simulation grid, so the two stay independent) and passed to the plots as data
(:class:`~pipeline.report.plots.Curve`, :class:`~pipeline.report.plots.Contour`):

* the linear flutter boundary lam_cr over the plotted axis (a contour of
  lam_cr(x, y) = lam when the load is fixed), or the flutter load on 1-D charts;
  where q = 0 is unstable unloaded (self-weight beyond the springs) also the
  divergence boundary below which it stays unstable (lam_stable > 0, dashed:
  ``linear.stability_window``); a line with no point on the chart is left out
  with a warning that says why, not drawn empty into the legend;
* where the load is an axis and the other axis acts through damping only (a damping
  parameter, or one the vanishing-damping load depends on while the undamped load
  does not, such as the damping ratio beta), the undamped and vanishing-damping
  loads as thin reference lines (``references='auto'``; True or False force them);
* the paper's two cases on the ziegler lam-mu map at the paper's parameters;
* the Hopf normal-form amplitude on lam bifurcation charts, and on a
  lam-q{i}(0) map in a panel of its own below the map.

A table with a third swept axis of a few values gets one set of maps per value
(``<stem>-stability-mu0.5.png``); ``at={'kappa': 2}`` picks a slice instead;
``column='growth_rate'`` draws that column instead of the default charts. A table
that sweeps a damping-distribution parameter (beta) also gets the
vanishing-damping chart lam_0(beta).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from pipeline.report import plots
from pipeline.report.plots import ChartLabels, Contour, Curve, Line, Plane, axis_labels

#: Folder (beside the results file) that receives the charts by default.
FIGURES_FOLDER = "figures"
DEFAULT_FORMAT = "png"
#: A third swept axis with at most this many values gets one chart set per value.
MAX_FACETS = 4
#: Resolution of the theory drawn over the charts (data, not literals in code).
FINE: dict[str, int] = {
    "line_points": 300,  # points along a boundary curve lam_cr(other axis)
    "contour_points": 36,  # points per axis of the lam_cr(x, y) grid contoured at fixed lam
    "reference_points": 40,  # points of the reference curves along an axis
    "ratio_points": 160,  # points of the damping-distribution chart
    "probe_points": 5,  # points that decide whether a reference varies along an axis
}
#: The load parameter (the flutter load is sought in it).
LOAD = "lam"
#: The paper's two cases on the ziegler lam-mu map: (lam, mu, label, marker), drawn
#: when the other parameters are the model's defaults (the paper's values).
PAPER_CASES: tuple[tuple[float, float, str, str], ...] = (
    (1.0, 0.1, "paper: stable", "o"),
    (4.0, 2.0, "paper: limit cycle", "*"),
)
REFERENCES = ("auto", True, False)
#: The start of the stable interval where q = 0 is unstable unloaded (self-weight
#: beyond the springs: divergence below it; ``linear.stability_window``).
RESTABILISING_LABEL = "linear divergence boundary (restabilisation)"
RESTABILISING_DASHES = (0, (4, 2))


# --------------------------------------------------------------------------- model and analysis


def model_of(config: Mapping | None, frame: pd.DataFrame | None = None):
    """The model a results file was computed with (``pipeline.study.store.results_model``:
    the config's ``model`` section {name, variant, n_links}; an older file without one
    is the ziegler model in the variant of ``solver.model``), the variant taken from
    the table's ``model`` column when the config names none."""
    from pipeline.study.store import results_model

    config = dict(config or {})
    section = dict(config["model"]) if isinstance(config.get("model"), Mapping) else {}
    named = section.get("variant") or (config.get("solver") or {}).get("model")
    if not named and frame is not None and "model" in frame and frame["model"].notna().any():
        section["variant"] = str(frame["model"].dropna().iloc[0])
    config["model"] = section
    return results_model(config)


class Analysis:
    """The theory the charts need, for one model: a thin adapter over
    ``pipeline.analysis`` (``flutter_load(model, **fixed)``,
    ``vanishing_damping_load(model, **fixed)``, ``hopf_point(model, **fixed)``) that
    tests can replace with closed forms. ``fixed``: parameter values, scalars or
    arrays (broadcast); the load and initial values are dropped. A computation the
    analysis refuses (ValueError) gives NaN (None for the Hopf point) and a warning,
    never a failed chart."""

    def __init__(self, model):
        self.model = model
        self.names = tuple(model.parameter_names)
        self.damping = tuple(spec.name for spec in model.parameters if spec.damping)
        self._last: tuple | None = None

    def _params(self, fixed: Mapping[str, object]) -> dict[str, object]:
        return {k: v for k, v in fixed.items() if k in self.names and k != LOAD}

    @staticmethod
    def _nan(fixed: Mapping[str, object]) -> np.ndarray:
        shape = np.broadcast_shapes(*(np.shape(v) for v in fixed.values()), (1,))
        return np.full(shape, np.nan)

    def _call(self, name: str, fixed: Mapping[str, object]) -> np.ndarray:
        from pipeline.analysis import linear

        fixed = self._params(fixed)
        try:
            return np.asarray(getattr(linear, name)(self.model, **fixed), dtype=float)
        except ValueError as err:
            warnings.warn(f"{self.model.key}: {name} not drawn: {err}", UserWarning, stacklevel=3)
            return self._nan(fixed)

    def _window(self, fixed: Mapping[str, object]):
        """``linear.stability_window`` at ``fixed``, the last one kept (a chart asks for
        its lam_cr and its lam_stable over the same points)."""
        from pipeline.analysis import linear

        key = tuple((k, np.shape(v), np.asarray(v, dtype=float).tobytes()) for k, v in sorted(fixed.items()))
        if self._last is None or self._last[0] != key:
            self._last = (key, linear.stability_window(self.model, **fixed))
        return self._last[1]

    def critical_load(self, **fixed) -> tuple[np.ndarray, np.ndarray]:
        """(lam_cr, kind): the load at which q = 0 loses stability (flutter or
        divergence, the end of its first stable interval) and 'flutter', 'divergence'
        or 'none' per point."""
        fixed = self._params(fixed)
        try:
            window = self._window(fixed)
        except ValueError as err:
            warnings.warn(f"{self.model.key}: critical load not drawn: {err}", UserWarning, stacklevel=2)
            nan = self._nan(fixed)
            return nan, np.full(nan.shape, "none")
        return np.asarray(window.lam_cr, dtype=float), np.asarray(window.kind)

    def flutter_load(self, **fixed) -> np.ndarray:
        """The critical load lam_cr of :meth:`critical_load`."""
        return self.critical_load(**fixed)[0]

    def restabilising_load(self, **fixed) -> np.ndarray:
        """lam_stable: where the first stable interval of the load starts (0 where q = 0
        is stable unloaded; the load that restabilises a column its own weight buckles
        otherwise; NaN: stable nowhere), ``linear.stability_window``."""
        fixed = self._params(fixed)
        try:
            return np.asarray(self._window(fixed).lam_stable, dtype=float)
        except ValueError as err:
            warnings.warn(f"{self.model.key}: divergence boundary not drawn: {err}", UserWarning, stacklevel=2)
            return self._nan(fixed)

    def vanishing_damping_load(self, **fixed) -> np.ndarray:
        """lim of lam_cr as the damping vanishes along the given direction; where the
        given damping values are all zero (an undamped table) they give no direction,
        and the model's default one (``linear._direction``: mu) is used."""
        fixed = self._params(fixed)
        given = [np.abs(np.asarray(fixed[name], dtype=float)) for name in self.damping if name in fixed]
        if given and not np.any(sum(np.broadcast_arrays(*given))):
            fixed = {k: v for k, v in fixed.items() if k not in self.damping}
        return self._call("vanishing_damping_load", fixed)

    def undamped_load(self, **fixed) -> np.ndarray:
        """lam_cr with every damping parameter zero."""
        return self.flutter_load(**{**self._params(fixed), **{name: 0.0 for name in self.damping}})

    def hopf(self, **fixed):
        """The Hopf point (lam_cr, type, predicted_amplitude(lam) -> (N, len(lam))), or
        None where there is none (no damping, divergence, no critical load)."""
        from pipeline.analysis import hopf

        try:
            return hopf.hopf_point(self.model, **{k: float(v) for k, v in self._params(fixed).items()})
        except ValueError:
            return None


# --------------------------------------------------------------------------- theory for a chart


def _first(value) -> float:
    return float(np.asarray(value, dtype=float).ravel()[0])


def _fine(model, name: str, lo: float, hi: float, log: bool, n: int) -> np.ndarray:
    """n points over [lo, hi] (geometric on a log axis) clipped to the parameter's
    allowed range (a chart's limits reach a little beyond its grid, which may end at
    a bound); an excluded bound is left out, and so is zero damping (the damped
    boundary jumps there: Ziegler's paradox, drawn as the undamped reference)."""
    if name not in model.parameter_names:
        return np.linspace(lo, hi, n)
    spec = model.spec(name)
    drop_lo = drop_hi = False
    if spec.upper is not None and hi >= spec.upper:
        hi, drop_hi = spec.upper, not spec.upper_inclusive
    if spec.lower is not None and lo <= spec.lower:
        lo, drop_lo = spec.lower, not spec.lower_inclusive or spec.damping or log
        if log:
            lo = max(lo, hi * 1e-6)
    if not hi > lo:
        return np.empty(0)
    count = n + int(drop_lo) + int(drop_hi)
    points = np.geomspace(lo, hi, count) if log else np.linspace(lo, hi, count)
    return points[int(drop_lo) : count - int(drop_hi)]


def _varies(values: np.ndarray) -> bool:
    finite = np.asarray(values, dtype=float)
    finite = finite[np.isfinite(finite)]
    return bool(finite.size > 1 and np.ptp(finite) > 1e-7 * max(1.0, np.abs(finite).max()))


def acts_through_damping(model, analysis: Analysis, name: str, lo: float, hi: float, fixed: Mapping) -> bool:
    """Whether parameter ``name`` matters to the flutter load only through damping: a
    damping parameter, or one the vanishing-damping load varies with while the
    undamped load does not (a damping ratio such as beta)."""
    if name in analysis.damping:
        return True
    if name not in model.parameter_names:
        return False
    points = _fine(model, name, lo, hi, lo > 0 and hi / lo > 20, FINE["probe_points"])
    if points.size < 2:
        return False
    over = {**fixed, name: points}
    return _varies(analysis.vanishing_damping_load(**over)) and not _varies(analysis.undamped_load(**over))


def _reference(
    values: np.ndarray, points: np.ndarray | None, other: str, label: str, gid: str, labels: ChartLabels
) -> Curve | None:
    values = np.asarray(values, dtype=float).ravel()
    load = labels.quantity(LOAD).short
    if points is not None and _varies(values):
        return Curve({LOAD: values, other: points}, f"{label} {load}({labels.quantity(other).short})", "reference", gid)
    finite = values[np.isfinite(values)]
    if not finite.size:
        return None
    return Curve({LOAD: [finite[0]]}, f"{label} {load} = {finite[0]:.4g}", "reference", gid)


def _say_not_drawn(model, what: str, name: str, points: np.ndarray, stable_nowhere: bool) -> None:
    """Warn that ``what`` has no point on the chart over ``points`` of ``name``, and why."""
    from pipeline.analysis.linear import default_lam_max

    lam_max = default_lam_max(model)
    why = f"q = 0 is unstable at every {LOAD} in [0, {lam_max:g}]" if stable_nowhere else (
        f"q = 0 stays stable up to {LOAD} = {lam_max:g}")  # fmt: skip
    warnings.warn(
        f"{model.key}: {what} not drawn: {why} for {name} in [{points.min():g}, {points.max():g}]",
        UserWarning,
        stacklevel=3,
    )


def _boundary_label(kind: np.ndarray) -> str:
    """'linear flutter boundary', or the stability boundary when some of it is divergence."""
    kinds = set(np.asarray(kind).ravel().tolist()) - {"none"}
    if "divergence" in kinds:
        return (
            "linear stability boundary (flutter and divergence)" if "flutter" in kinds else "linear divergence boundary"
        )
    return "linear flutter boundary"


def _restabilising_line(analysis: Analysis, fixed: Mapping, labels: ChartLabels) -> list[Curve]:
    """The load below which q = 0 is unstable (divergence), as a line across a chart
    whose load axis is the only parameter axis; none where q = 0 is stable unloaded."""
    lam_stable = _first(analysis.restabilising_load(**fixed))
    if not (np.isfinite(lam_stable) and lam_stable > 0):
        return []
    label = f"{RESTABILISING_LABEL} {labels.value(LOAD, lam_stable)}"
    return [Curve({LOAD: [lam_stable]}, label, gid="divergence_boundary", style={"linestyle": RESTABILISING_DASHES})]


def _hopf_amplitudes(point, lam: np.ndarray) -> np.ndarray:
    """(N, len(lam)) predicted amplitudes of the coordinates (NaN: no stable cycle)."""
    amps = point.predicted_amplitude(lam)
    return np.atleast_2d(np.asarray(amps, dtype=float))


def _hopf_kind(point) -> str:
    return str(getattr(point, "type", "")).split(".")[-1].lower()


def plane_theory(model, p: Plane, analysis: Analysis | None = None, references: bool | str = "auto") -> list:
    """The theory items of a map over the plane ``p``."""
    analysis = analysis or Analysis(model)
    labels = p.labels
    params = set(model.parameter_names)
    fixed = {k: v for k, v in p.fixed.items() if k in params}
    items: list = []
    if LOAD in (p.x, p.y):
        other = p.y if p.x == LOAD else p.x
        lo, hi = p.limits(other)
        log = p.is_log(other)
        points = None
        if other in params:
            points = _fine(model, other, lo, hi, log, FINE["line_points"])
            if points.size:
                over = {**fixed, other: points}
                lam_cr, kind = analysis.critical_load(**over)
                lam_stable = np.asarray(analysis.restabilising_load(**over), dtype=float)
                if np.isfinite(lam_cr).any():
                    items.append(Curve({LOAD: lam_cr, other: points}, _boundary_label(kind), gid="flutter_boundary"))
                else:
                    _say_not_drawn(model, "linear stability boundary", other, points, np.isnan(lam_stable).all())
                with np.errstate(invalid="ignore"):
                    lam_stable = np.where(lam_stable > 0, lam_stable, np.nan)
                if np.isfinite(lam_stable).any():
                    items.append(
                        Curve({LOAD: lam_stable, other: points}, RESTABILISING_LABEL, gid="divergence_boundary",
                              style={"linestyle": RESTABILISING_DASHES})
                    )  # fmt: skip
        else:
            lam_cr = _first(analysis.flutter_load(**fixed))
            if np.isfinite(lam_cr):
                items.append(
                    Curve({LOAD: [lam_cr]}, f"linear flutter load {labels.value(LOAD, lam_cr)}", gid="flutter_boundary")
                )
            items += _restabilising_line(analysis, fixed, labels)
        wanted = references is True or (
            references == "auto" and acts_through_damping(model, analysis, other, lo, hi, fixed)
        )
        if wanted:
            ref_points = None
            over = dict(fixed)
            if other in params and other not in analysis.damping:
                ref_points = _fine(model, other, lo, hi, log, FINE["reference_points"])
                over[other] = ref_points
            for compute, label, gid in (
                (analysis.undamped_load, "undamped", "undamped_load"),
                (analysis.vanishing_damping_load, "vanishing damping", "vanishing_damping_limit"),
            ):
                curve = _reference(compute(**over), ref_points, other, label, gid, labels)
                if curve is not None:
                    items.append(curve)
        items += _paper_cases(model, p)
        items += _hopf_panel(model, p, analysis, fixed)
    else:
        axes = [name for name in (p.x, p.y) if name in params]
        lam = fixed.get(LOAD)
        if lam is None:
            return items
        if len(axes) == 2:
            n = FINE["contour_points"]
            xs = _fine(model, p.x, *p.xlim, p.xlog, n)
            ys = _fine(model, p.y, *p.ylim, p.ylog, n)
            if xs.size and ys.size:
                gx, gy = np.meshgrid(xs, ys)
                z = analysis.flutter_load(**{**fixed, p.x: gx.ravel(), p.y: gy.ravel()}).reshape(gx.shape)
                if np.isfinite(z).any():
                    items.append(
                        Contour(p.x, p.y, xs, ys, z, float(lam), "linear flutter boundary", gid="flutter_boundary")
                    )
        elif len(axes) == 1:
            items += _crossings(model, analysis, axes[0], *p.limits(axes[0]), p.is_log(axes[0]), fixed, labels)
    return items


def _crossings(
    model, analysis: Analysis, name: str, lo: float, hi: float, log: bool, fixed: Mapping, labels: ChartLabels
) -> list[Curve]:
    """Where lam_cr(name) crosses the fixed load: straight lines on a parameter axis."""
    points = _fine(model, name, lo, hi, log, FINE["line_points"])
    if points.size < 2:
        return []
    excess = analysis.flutter_load(**{**fixed, name: points}) - float(fixed[LOAD])
    i = np.flatnonzero(
        np.isfinite(excess[:-1]) & np.isfinite(excess[1:]) & (np.sign(excess[:-1]) != np.sign(excess[1:]))
    )
    if not i.size:
        return []
    t = excess[i] / (excess[i] - excess[i + 1])
    at = points[i] + t * (points[i + 1] - points[i])
    label = f"linear flutter boundary ({labels.quantity(LOAD).short}$_{{cr}}$ = {float(fixed[LOAD]):.4g})"
    return [Curve({name: at}, label, gid="flutter_load")]


def _paper_cases(model, p: Plane) -> list[Curve]:
    if model.name != "ziegler" or {p.x, p.y} != {LOAD, "mu"}:
        return []
    defaults = model.defaults
    if any(not np.isclose(p.fixed.get(n, defaults[n]), defaults[n]) for n in ("c", "kappa", "beta", "gamma")):
        return []
    return [
        Curve({LOAD: [lam], "mu": [mu]}, label, role="case", gid="paper_case", marker=marker)
        for lam, mu, label, marker in PAPER_CASES
    ]


def _hopf_panel(model, p: Plane, analysis: Analysis, fixed: Mapping) -> list[Curve]:
    """On a lam-q{i}(0) map: the Hopf cycle amplitude of q_i against lam, for a panel
    below the map (initial states above it start outside the small cycle)."""
    other = p.y if p.x == LOAD else p.x
    if p.x != LOAD or other not in model.initial_names or not other.startswith("q"):
        return []
    coordinate = other[:-2]
    index = list(model.coordinate_names).index(coordinate)
    point = analysis.hopf(**fixed)
    if point is None or not np.isfinite(point.lam_cr) or not p.xlim[1] > point.lam_cr:
        return []
    lam = np.linspace(point.lam_cr, p.xlim[1], FINE["line_points"])
    amps = _hopf_amplitudes(point, lam)
    if index >= amps.shape[0] or not np.isfinite(amps[index]).all():
        return []
    symbol = p.labels.quantity(coordinate).short
    return [
        Curve(
            {LOAD: lam, f"amplitude_{coordinate}": amps[index]},
            f"Hopf cycle amplitude {symbol} ({_hopf_kind(point)})",
            "prediction",
            "hopf_prediction",
        )
    ]


def line_theory(model, view: Line, analysis: Analysis | None = None) -> list[Curve]:
    """The theory items of a 1-D chart along ``view.axis``."""
    analysis = analysis or Analysis(model)
    params = set(model.parameter_names)
    fixed = {k: v for k, v in view.fixed.items() if k in params}
    labels = view.labels
    if view.axis != LOAD:
        if view.axis in params and LOAD in fixed:
            return _crossings(model, analysis, view.axis, *view.limits, view.log, fixed, labels)
        return []
    items: list[Curve] = []
    lam_cr = _first(analysis.flutter_load(**fixed))
    if np.isfinite(lam_cr):
        items.append(Curve({LOAD: [lam_cr]}, f"linear flutter load {labels.value(LOAD, lam_cr)}", gid="flutter_load"))
    items += _restabilising_line(analysis, fixed, labels)
    point = analysis.hopf(**fixed)
    hi = view.limits[1]
    if point is None or not np.isfinite(point.lam_cr) or not hi > point.lam_cr:
        return items
    lam = np.linspace(point.lam_cr, hi, FINE["line_points"])
    kind = _hopf_kind(point)
    amps = _hopf_amplitudes(point, lam)
    for i, coordinate in enumerate(model.coordinate_names[: amps.shape[0]]):
        if np.isfinite(amps[i]).sum() >= 2:
            items.append(
                Curve(
                    {LOAD: lam, f"amplitude_{coordinate}": amps[i]},
                    f"Hopf prediction {labels.quantity(coordinate).short} ({kind})",
                    "prediction",
                    "hopf_prediction",
                    style={"linestyle": plots.REFERENCE_DASHES[i % 3]},
                )
            )
    if np.isfinite(amps).all() and amps.shape[0] > 1:
        items.append(
            Curve(
                {LOAD: lam, "amplitude": amps.max(axis=0)},
                f"Hopf prediction max ({kind})",
                "prediction",
                "hopf_prediction",
            )
        )
    return items


def damping_chart(
    frame: pd.DataFrame, model, ratio: str, analysis: Analysis | None = None, labels: ChartLabels | None = None
) -> Figure | None:
    """lam_0(ratio) over the table's range of ``ratio``, with the finite-damping
    boundaries at the table's values of the first damping parameter, and the
    undamped load; None when the ratio is not positive (no log axis)."""
    analysis = analysis or Analysis(model)
    labels = labels or axis_labels(model)
    lo, hi = float(frame[ratio].min()), float(frame[ratio].max())
    if not lo > 0:
        lo = hi * 1e-3 if hi > 0 else np.nan
    if not (np.isfinite(lo) and hi > lo):
        return None
    values = np.geomspace(lo, hi, FINE["ratio_points"])
    first = frame.iloc[0]
    fixed = {n: float(first[n]) for n in model.parameter_names if n in frame and n not in (LOAD, ratio)}
    lam_0 = analysis.vanishing_damping_load(**{**fixed, ratio: values})
    undamped = _first(analysis.undamped_load(**fixed))
    curves: dict[float, np.ndarray] = {}
    curve_name = next((n for n in analysis.damping if n in frame), None)
    if curve_name is not None:
        for value in sorted(frame[curve_name].unique()):
            if value > 0:
                curves[float(value)] = analysis.flutter_load(**{**fixed, ratio: values, curve_name: float(value)})
    return plots.damping_distribution_chart(
        values, lam_0, undamped, curves, ratio_name=ratio, curve_name=curve_name or "mu", load_name=LOAD, labels=labels
    )


# --------------------------------------------------------------------------- the set of charts


def _value_tag(name: str, value: float) -> str:
    return f"{name}{value:g}"


def _map_figures(frame, model, labels, analysis, at, column, x, y, references, coordinate) -> dict[str, Figure]:
    p = plots.plane(frame, x, y, at, labels)
    theory = plane_theory(model, p, analysis, references)
    draw_refs = references is not False
    figures: dict[str, Figure] = {}
    if column is not None:
        figures[f"map-{column}"] = plots.value_map(
            frame, column, p.x, p.y, at=at, labels=labels, theory=theory, references=draw_refs
        )
        return figures
    figures["stability"] = plots.stability_map(
        frame, p.x, p.y, at=at, labels=labels, theory=theory, references=draw_refs
    )
    boundary = [item for item in theory if getattr(item, "role", "") in ("boundary", "prediction")]
    figures["amplitude"] = plots.amplitude_map(
        frame, p.x, p.y, at=at, labels=labels, theory=boundary, coordinate=coordinate
    )
    return figures


def figures_for(
    frame: pd.DataFrame,
    model,
    *,
    at: Mapping[str, float | str] | None = None,
    column: str | None = None,
    x: str | None = None,
    y: str | None = None,
    references: bool | str = "auto",
    coordinate: str | None = None,
    analysis: Analysis | None = None,
) -> dict[str, Figure]:
    """Every chart of the table, by name: one free swept axis -> bifurcation and
    growth charts (or ``column`` against it); two -> stability and amplitude maps (or
    a map of ``column``); three with a facet axis of at most MAX_FACETS values -> the
    maps per value of that axis; more -> the maps of one slice (``at``, else the first
    values, with a warning); plus the damping-distribution chart of a swept ratio."""
    if references not in REFERENCES:
        raise ValueError(f"references must be one of {REFERENCES}, got {references!r}")
    labels = axis_labels(model)
    if "amplitude" in frame and "amplitude" not in labels.axis_names:  # an initial.along sweep
        labels = plots.along_labels(labels)
    analysis = analysis or Analysis(model)
    at = dict(at or {})
    swept = plots.swept_axes(frame, labels)
    free = [name for name in swept if name not in at]
    figures: dict[str, Figure] = {}
    if len(free) == 1:
        view = plots.line(frame, free[0], at, labels)
        theory = line_theory(model, view, analysis)
        if column is not None:
            figures[f"line-{column}"] = plots.line_chart(frame, column, view.axis, at=at, labels=labels, theory=theory)
        else:
            figures["bifurcation"] = plots.bifurcation_chart(frame, view.axis, at=at, labels=labels, theory=theory)
            figures["growth"] = plots.growth_rate_chart(frame, view.axis, at=at, labels=labels, theory=theory)
    elif len(free) >= 2:
        shown = [name for name in (x, y) if name is not None]
        # The facet: the free axis of fewest values that is not drawn (nor the load, kept on x).
        candidates = [n for n in free if n not in shown and (n != labels.load or len(shown) == 2)]
        facet = min(candidates, key=lambda n: frame[n].nunique()) if len(free) == 3 and candidates else None
        if facet is not None and frame[facet].nunique() <= MAX_FACETS:
            for value in sorted(frame[facet].unique()):
                chosen = {**at, facet: float(value)}
                for name, fig in _map_figures(
                    frame, model, labels, analysis, chosen, column, x, y, references, coordinate
                ).items():
                    figures[f"{name}-{_value_tag(facet, value)}"] = fig
        else:
            figures.update(_map_figures(frame, model, labels, analysis, at, column, x, y, references, coordinate))
    if column is None:
        for name in free:
            if name == LOAD or name not in model.parameter_names or name in analysis.damping:
                continue
            lo, hi = float(frame[name].min()), float(frame[name].max())
            first = frame.iloc[0]
            fixed = {n: float(first[n]) for n in model.parameter_names if n in frame}
            if lo > 0 and acts_through_damping(model, analysis, name, lo, hi, fixed):
                fig = damping_chart(frame, model, name, analysis, labels)
                if fig is not None:
                    figures["damping" if "damping" not in figures else f"damping-{name}"] = fig
    return figures


def chart_paths(
    results: Path, names: list[str], out: Path | None, fmt: str | None, folder: Path | None = None
) -> dict[str, Path]:
    """Where each chart goes: ``<folder>/<stem>-<chart>.<fmt>``, the folder being
    ``<results dir>/figures`` by default; with ``out`` the first chart (the stability
    map) goes to ``out`` and the others beside it as ``<out stem>-<chart><suffix>``."""
    if out is None:
        suffix = f".{fmt or DEFAULT_FORMAT}"
        folder = folder or results.parent / FIGURES_FOLDER
        return {name: folder / f"{results.stem}-{name}{suffix}" for name in names}
    suffix = out.suffix or f".{fmt or DEFAULT_FORMAT}"
    first, *rest = names
    paths = {first: out if out.suffix else out.with_suffix(suffix)}
    paths.update({name: out.with_name(f"{out.stem}-{name}{suffix}") for name in rest})
    return paths


def write_charts(
    results: Path,
    out: Path | None = None,
    fmt: str | None = None,
    folder: Path | None = None,
    *,
    dpi: float | None = None,
    figsize: tuple[float, float] | None = None,
    style: str = "default",
    at: Mapping[str, float | str] | None = None,
    column: str | None = None,
    x: str | None = None,
    y: str | None = None,
    references: bool | str = "auto",
    coordinate: str | None = None,
    check: Callable[[list[Path]], None] | None = None,
) -> list[Path]:
    """Draw every chart that fits the table in ``results`` and save it; returns the
    paths. ``style``: 'default' or 'paper' (one column, 8 pt, 300 dpi); ``dpi`` and
    ``figsize`` (inches) override the style; ``at``, ``column``, ``x``, ``y``,
    ``references``, ``coordinate``: see :func:`figures_for`; ``check``: called with
    every chart's path once the charts (and so their names) are known, before the
    first is saved (the CLI refuses files that are not earlier figures there)."""
    from pipeline.study.store import read_results

    results = Path(results)
    out = Path(out) if out is not None else None
    folder = Path(folder) if folder is not None else None
    frame, config = read_results(results, grid=True)
    model = model_of(config, frame)
    rc = {"figure.figsize": tuple(figsize)} if figsize is not None else {}
    with plots.plot_style(style, **rc):
        with warnings.catch_warnings():
            warnings.simplefilter("default", UserWarning)  # a slice warning is said, never raised
            figures = figures_for(
                frame, model, at=at, column=column, x=x, y=y, references=references, coordinate=coordinate
            )
        if not figures:
            swept = plots.swept_axes(frame, axis_labels(model))
            if swept:
                raise ValueError(f"{results}: at= fixes every swept axis ({', '.join(swept)}): no chart to draw")
            raise ValueError(f"{results}: nothing is swept, so there is no chart to draw")
        paths = chart_paths(results, list(figures), out, fmt, folder)
        if check is not None:
            check([paths[name] for name in figures])
        from pipeline.study.store import remove_stale_temporaries

        for name in figures:  # a killed earlier write's temporaries (plots.py imports nothing of ours)
            remove_stale_temporaries(paths[name])
        return [plots.save_figure(figures[name], paths[name], fmt, dpi=dpi) for name in figures]


def beck_chart(report: dict, figsize: tuple[float, float] | None = None):
    """The chain's undamped and vanishing-damping loads p_N = N^2 lam_N against N,
    with their limits, from a ``verify beck`` report (data in, Figure out)."""
    linear = report["linear"]
    n = linear["undamped"]["n_links"]
    keep = [i for i, p in enumerate(linear["undamped"]["p"]) if p is not None]  # N = 1 has no flutter load
    series = {
        "undamped": [linear["undamped"]["p"][i] for i in keep],
        "joint damping → 0": [linear["vanishing_damping"]["p"][i] for i in keep],
    }
    limits = {
        "undamped": (linear["limits"]["undamped"]["limit"], linear["limits"]["undamped"]["error"]),
        "joint damping → 0": (
            linear["limits"]["vanishing_damping"]["limit"], linear["limits"]["vanishing_damping"]["error"]
        ),
    }  # fmt: skip
    return plots.convergence_chart(
        [n[i] for i in keep], series, limits, y_label="flutter load $p = F L^2 / EI$",
        title="Beck's column as the limit of the follower chain\n(Beck 1952: 20.05)", figsize=figsize,
    )  # fmt: skip
