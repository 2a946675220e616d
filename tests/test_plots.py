"""Tests of pipeline.report.plots (and the theory plumbing of pipeline.report.charts):
the artist tree of each chart, not pixels, on synthetic tables of the ziegler
(2 coordinates) and chain (N = 3) schemas; labels and units from the model's
metadata; theory passed in as data; atomic figure saving."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure
from matplotlib.image import imread

from pipeline.models import get_model
from pipeline.report import charts, plots
from pipeline.report.plots import Contour, Curve
from pipeline.report.trajectory import phase_coordinates, trajectory_figure, trajectory_frame
from pipeline.study.store import CATEGORIES

LAM_0 = 41.0 / 28.0  # vanishing-damping flutter load of ziegler, kappa = beta = 1, gamma = 0
UNDAMPED = 3.5 - math.sqrt(2.0)  # undamped flutter load
LABEL_ORDER = ("stable", "limit_cycle", "flutter", "divergence", "neutral", "undetermined")
ZIEGLER = get_model("ziegler")
CHAIN = get_model("chain", n_links=3)


def lam_cr(mu, c=1.0):
    """Routh-Hurwitz closed form of model.md (ziegler; used as a stand-in for the chain)."""
    return LAM_0 + np.asarray(mu, dtype=float) ** 2 / (2.0 * np.asarray(c, dtype=float))


def results(model=ZIEGLER, **axes) -> pd.DataFrame:
    """A synthetic results table on the full grid of ``axes`` (others: the model's
    defaults), in the model's schema (amplitude_q1..qN, q1_0..qN_0, v1_0..vN_0);
    labels from the closed-form boundary."""
    names = list(axes)
    mesh = np.meshgrid(*(np.asarray(axes[n], float) for n in names), indexing="ij")
    n = mesh[0].size if mesh else 1
    base = {**model.defaults, **model.initial_defaults}
    columns: dict[str, np.ndarray] = {"point": np.arange(n)}
    columns.update({name: np.full(n, float(v)) for name, v in base.items()})
    for name, grid in zip(names, mesh, strict=True):
        columns[name] = grid.ravel()
    lam, mu, c = columns["lam"], columns["mu"], columns["c"]
    critical = np.where(mu > 0, lam_cr(mu, c), UNDAMPED)
    unstable = lam >= critical
    label = np.where(
        mu == 0,
        np.where(unstable, "flutter", "neutral"),
        np.where(~unstable, "stable", np.where(lam < critical + 2.0, "limit_cycle", "flutter")),
    )
    label = np.where(np.abs(lam - critical) < 0.05, "undetermined", label)
    cycle = label == "limit_cycle"
    amp = np.where(cycle, 0.1 * np.sqrt(np.clip(lam - critical, 0, None)), np.where(label == "stable", 1e-9, 5.0))
    columns["model"] = np.full(n, model.variant)
    columns["label"] = label
    for i in range(1, model.n_dof + 1):
        columns[f"amplitude_q{i}"] = amp * (1.0 + 0.6 * (i - 1))
    columns.update(
        growth_rate=np.where(cycle, 0.0, 0.05 * (lam - critical)),
        growth_rate_stderr=np.full(n, 1e-5),
        late_growth_rate=np.where(cycle, 0.0, 0.05 * (lam - critical)),
        late_growth_rate_stderr=np.full(n, 1e-5),
        start_amplitude=np.full(n, 0.01),
        peak_amplitude=np.maximum(amp, 0.01),
        final_speed=amp,
        turns=np.full(n, 40),
        certified=cycle,
        cycle_period=np.where(cycle, 4.0, np.nan),
        cycle_amplitude=np.where(cycle, amp, np.nan),
        floquet_max=np.where(cycle, 0.5, np.nan),
        period=np.full(n, 4.0),
        escape_time=np.where(label == "flutter", 50.0, np.nan),
        decay_time=np.full(n, np.nan),
        initial_amplitude=np.full(n, 0.01),
        settled_amplitude=amp,
        envelope_spread=np.full(n, 0.01),
        envelope_groups=np.full(n, 6),
        settled_duration=np.full(n, 100.0),
        crossings=np.full(n, 20),
        t_end_used=np.full(n, 200.0),
        dt=np.full(n, 0.01),
        step_checked=np.zeros(n, dtype=bool),
        linear_abscissa=0.05 * (lam - critical),
        linear_label=np.where(unstable, "flutter", "stable"),
        inferred=np.zeros(n, dtype=bool),
        cycle_status=np.full(n, "not_shot", dtype=object),
    )
    frame = pd.DataFrame(columns)
    frame["cycle_status"] = pd.Categorical(frame["cycle_status"], categories=CATEGORIES["cycle_status"])
    frame["label"] = pd.Categorical(frame["label"], categories=LABEL_ORDER)
    frame["model"] = pd.Categorical(frame["model"], categories=("cubic", "exact"))
    frame["linear_label"] = pd.Categorical(
        frame["linear_label"], categories=("stable", "flutter", "neutral", "divergence")
    )
    return frame


LAM = np.linspace(0.5, 6.0, 12)
MU = np.linspace(0.0, 2.1, 8)
ZL = plots.axis_labels(ZIEGLER)
CL = plots.axis_labels(CHAIN)


class ClosedForm(charts.Analysis):
    """The ziegler linear theory in closed form (fast, independent of pipeline.analysis)."""

    def critical_load(self, **fixed):
        lam = self.flutter_load(**fixed)
        return lam, np.full(lam.shape, "flutter")

    def flutter_load(self, **fixed):
        mu = np.asarray(fixed.get("mu", self.model.defaults["mu"]), float)
        c = np.asarray(fixed.get("c", 1.0), float)
        return np.where(mu > 0, lam_cr(mu, c), UNDAMPED) + 0 * np.asarray(fixed.get("beta", 1.0), float)

    def vanishing_damping_load(self, **fixed):
        beta = np.asarray(fixed.get("beta", 1.0), float)
        return LAM_0 + 0.3 * np.log(beta) ** 2 + 0 * np.asarray(fixed.get("c", 1.0), float)

    def restabilising_load(self, **fixed):
        return 0.0 * self.flutter_load(**fixed)  # gamma = 0: stable unloaded

    def hopf(self, **fixed):
        mu = float(fixed.get("mu", 0.1))

        class Point:
            lam_cr = float(lam_cr(mu))
            type = "supercritical"
            growth_rate_slope = 0.2

            def predicted_amplitude(self, lam):
                root = np.sqrt(np.maximum(np.asarray(lam) - self.lam_cr, 0.0))
                return 0.1 * root, 0.16 * root

        return Point() if mu > 0 else None


def by_gid(fig: Figure, gid: str) -> list:
    return [a for a in fig.findobj() if a.get_gid() == gid]


def legend_texts(fig: Figure) -> list[str]:
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend()] + list(fig.legends)
    return [t.get_text() for legend in legends for t in legend.get_texts()]


def boundary(frame, x="lam", y="mu", n=200) -> list[Curve]:
    mu = np.linspace(1e-3, float(frame[y].max()) * 1.1, n)
    return [Curve({x: lam_cr(mu), y: mu}, "linear flutter boundary", gid="flutter_boundary")]


@pytest.fixture(scope="module")
def lam_mu():
    return results(lam=LAM, mu=MU)


@pytest.fixture(scope="module")
def lam_mu_map(lam_mu):
    theory = boundary(lam_mu) + [
        Curve({"lam": [UNDAMPED]}, "undamped", "reference", "undamped_load"),
        Curve({"lam": [1.0], "mu": [0.1]}, "paper: stable", "case", "paper_case", marker="o"),
        Curve({"lam": [40.0], "mu": [0.1]}, "out of range", "case", "paper_case"),
    ]
    return plots.stability_map(lam_mu, labels=ZL, theory=theory)


# --------------------------------------------------------------------------- no physics in plots


def test_plots_imports_no_physics():
    code = (
        "import sys, pipeline\n"
        "before = set(sys.modules)\n"
        "import pipeline.report.plots, pipeline.report.trajectory\n"
        "bad = sorted(m for m in set(sys.modules) - before if m.startswith(('pipeline.analysis', 'pipeline.models',"
        " 'pipeline.engines', 'pipeline.study', 'pipeline.classification', 'sympy', 'numba')))\n"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
    source = Path(plots.__file__).read_text() + Path(trajectory_figure.__code__.co_filename).read_text()
    assert "from pipeline" not in source and "import pipeline" not in source


# --------------------------------------------------------------------------- metadata


def test_axis_labels_from_model_metadata():
    mu = ZIEGLER.spec("mu")
    assert ZL.quantity("mu").symbol == mu.symbol and ZL.quantity("mu").unit == mu.unit
    assert ZL.label("mu") == "damping $\\mu$ [1/s]"
    assert ZL.label("c") == "stiffness $c$ [1/s²]"
    assert ZL.label("lam") == "follower load $\\lambda$"  # dimensionless: no brackets
    assert ZL.label("q1_0") == "initial angle $q_{1}(0)$ [rad]"
    assert ZL.label("v2_0") == "initial rate $\\dot q_{2}(0)$ [rad/s]"
    assert ZL.value("c", 1.0) == "$c$ = 1 s⁻²"  # not "c = 1 1/s²"
    assert ZL.lower["mu"] == (0.0, True) and ZL.lower["c"] == (0.0, False)
    assert CL.parameters == CHAIN.parameter_names and CL.initial == CHAIN.initial_names
    assert CL.coordinates == ("q1", "q2", "q3") and "N = 3" in CL.model
    assert CL.label("tip_mass").endswith("$\\alpha$")
    assert CL.label("amplitude_q3") == "amplitude $\\max|q_{3}|$ [rad]"


def test_labels_and_units_on_chart_axes(lam_mu_map):
    ax = lam_mu_map.axes[0]
    assert ax.get_xlabel() == ZL.label("lam") and ax.get_ylabel() == ZL.label("mu")
    title = ax.get_title(loc="left")
    assert "ziegler (cubic)" in title and "$\\kappa$ = 1" in title and "$c$ = 1 s⁻²" in title
    assert "$q_i(0)$" not in title and "$q_{1}(0)$ = 0.01 rad" in title  # N = 2: each coordinate


def test_labels_guessed_without_a_model():
    labels = plots.labels_from_frame(results(CHAIN, lam=LAM[:3], mu=MU[:3]))
    assert labels.parameters == CHAIN.parameter_names
    assert labels.initial == CHAIN.initial_names and labels.coordinates == ("q1", "q2", "q3")


# --------------------------------------------------------------------------- maps


def test_cells_coloured_with_readable_names_and_flutter_hatched(lam_mu, lam_mu_map):
    (mesh,) = by_gid(lam_mu_map, "labels")
    codes = np.asarray(mesh.get_array()).reshape(MU.size, LAM.size)
    order = [n for n in plots.LABEL_COLOURS if n in LABEL_ORDER]
    expected = lam_mu.sort_values(["mu", "lam"])["label"].astype(str).to_numpy().reshape(MU.size, LAM.size)
    assert np.all(np.asarray(order)[codes.astype(int)] == expected)
    texts = legend_texts(lam_mu_map)
    assert "limit cycle" in texts and "limit_cycle" not in texts
    (hatch,) = by_gid(lam_mu_map, "hatch-flutter")
    assert hatch.get_hatch() == plots.LABEL_HATCHES["flutter"]
    assert len(hatch.get_paths()) == int((lam_mu["label"] == "flutter").sum())
    flutter_patch = next(h for h in lam_mu_map.axes[0].get_legend().legend_handles if h.get_label() == "flutter")
    assert flutter_patch.get_hatch() == plots.LABEL_HATCHES["flutter"]
    assert plots.LABEL_COLOURS["flutter"] == "#D55E00" and plots.LABEL_COLOURS["limit_cycle"] == "#E69F00"


def test_theory_drawn_as_given(lam_mu, lam_mu_map):
    (line,) = by_gid(lam_mu_map, "flutter_boundary")
    np.testing.assert_allclose(line.get_xdata(), lam_cr(line.get_ydata()))
    (ref,) = by_gid(lam_mu_map, "undamped_load")
    np.testing.assert_allclose(ref.get_xdata(), UNDAMPED)
    assert ref.get_linewidth() < line.get_linewidth() and not ref.get_path_effects()
    assert [a.get_label() for a in by_gid(lam_mu_map, "paper_case")] == ["paper: stable"]  # the other is outside
    no_refs = plots.stability_map(lam_mu, labels=ZL, theory=[*boundary(lam_mu), *by_gid_curves()], references=False)
    assert not by_gid(no_refs, "undamped_load") and by_gid(no_refs, "flutter_boundary")


def by_gid_curves():
    return [Curve({"lam": [UNDAMPED]}, "undamped", "reference", "undamped_load")]


def test_transposed_axes():
    frame = results(lam=LAM, mu=MU)
    fig = plots.stability_map(frame, x="mu", y="lam", labels=ZL, theory=boundary(frame))
    (line,) = by_gid(fig, "flutter_boundary")
    np.testing.assert_allclose(line.get_ydata(), lam_cr(line.get_xdata()))
    assert fig.axes[0].get_xlabel() == ZL.label("mu")


def test_log_axis_plain_tick_labels():
    mu = np.geomspace(0.25, 4.0, 9)
    fig = plots.stability_map(results(lam=LAM, c=mu), labels=ZL)
    ax = fig.axes[0]
    assert ax.get_yscale() == "log"
    fig.canvas.draw()
    texts = [t.get_text() for t in ax.get_yticklabels(minor=True) + ax.get_yticklabels()]
    texts = [t for t in texts if t]
    assert texts and all("times" not in t and "^" not in t for t in texts)
    assert {"0.5", "1", "2"} <= set(texts)


def test_values_grid_cells_clipped_to_domain():
    mu = np.array([0.0, 0.05, 0.5, 2.0])  # a values: list, irregular
    lam = np.array([1.0, 2.0, 3.5, 20.0])
    fig = plots.stability_map(results(lam=lam, mu=mu), labels=ZL)
    assert fig.axes[0].get_ylim() == (0.0, 2.0)  # no cell past the data (nor below mu = 0)
    assert fig.axes[0].get_xlim() == (1.0, 20.0)
    regular = plots.stability_map(results(lam=LAM, mu=np.linspace(0.0, 2.1, 8)), labels=ZL)
    assert regular.axes[0].get_ylim() == (0.0, pytest.approx(2.1 + 0.15))  # half a step, but not below 0
    edges = plots.cell_edges(np.linspace(0.0, 2.0, 5), False, (0.0, True))
    np.testing.assert_allclose(edges, [0.0, 0.25, 0.75, 1.25, 1.75, 2.25])


def test_inferred_cells_dotted():
    frame = results(lam=LAM, mu=MU)
    frame.loc[frame.index[:5], "inferred"] = True
    fig = plots.stability_map(frame, labels=ZL)
    (dots,) = by_gid(fig, "inferred")
    assert len(dots.get_paths()) == 5 and dots.get_hatch() == plots.INFERRED_HATCH
    assert "inferred (refinement)" in legend_texts(fig)


def test_three_axes_warn_and_slice_selection():
    frame = results(lam=LAM[::2], mu=MU[::2], kappa=[0.5, 1.0, 2.0])
    with pytest.warns(UserWarning, match=r"kappa = 0.5 \(the first of 3"):
        first = plots.stability_map(frame, labels=ZL)
    assert "(first of 3)" in first.axes[0].get_title(loc="left")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p = plots.plane(frame, at={"kappa": 2}, labels=ZL)
        fig = plots.stability_map(frame, at={"kappa": 2}, labels=ZL)
    assert (p.x, p.y) == ("lam", "mu") and p.fixed["kappa"] == 2.0 and len(p.frame) == LAM[::2].size * MU[::2].size
    assert "$\\kappa$ = 2" in fig.axes[0].get_title(loc="left")
    with pytest.raises(ValueError, match="not a value of this table.*0.5, 1, 2"):
        plots.plane(frame, at={"kappa": 3}, labels=ZL)
    with pytest.raises(ValueError, match="unknown name"):
        plots.plane(frame, at={"stiffness": 3}, labels=ZL)
    # at the value as written, even when stored with rounding noise
    frame.loc[frame["kappa"] == 1.0, "kappa"] = 0.1 + 0.2 + 0.7  # 1.0000000000000002 or so
    assert len(plots.plane(frame, at={"kappa": 1.0}, labels=ZL).frame) == LAM[::2].size * MU[::2].size


def test_any_column_map():
    frame = results(lam=LAM, mu=MU)
    fig = plots.value_map(frame, "growth_rate", labels=ZL)
    (mesh,) = by_gid(fig, "values")
    assert isinstance(mesh.norm, plots.TwoSlopeNorm)  # both signs: diverging about 0
    assert fig.axes[1].get_ylabel() == "envelope growth rate $\\sigma$ [1/s]"
    categorical = plots.value_map(frame, "linear_label", labels=ZL)
    assert by_gid(categorical, "labels")
    with pytest.raises(ValueError, match="no column"):
        plots.value_map(frame, "nope", labels=ZL)


def test_amplitude_map_max_or_chosen_coordinate_chain():
    frame = results(CHAIN, lam=LAM, mu=MU)
    fig = plots.amplitude_map(frame, labels=CL, theory=boundary(frame))
    (mesh,) = by_gid(fig, "amplitude")
    ordered = frame.sort_values(["mu", "lam"])
    values = np.ma.masked_invalid(np.asarray(mesh.get_array(), float).reshape(MU.size, LAM.size))
    cycle = (ordered["label"].astype(str) == "limit_cycle").to_numpy().reshape(MU.size, LAM.size)
    assert np.array_equal(~np.ma.getmaskarray(values), cycle)
    np.testing.assert_allclose(
        values.compressed(), ordered["amplitude_q3"].to_numpy().reshape(MU.size, LAM.size)[cycle]
    )
    assert "[rad]" in fig.axes[1].get_ylabel()
    texts = legend_texts(fig)
    assert {"stable", "flutter"} <= set(texts)  # other labels stay apart, not one grey
    assert by_gid(fig, "hatch-flutter")
    q1 = plots.amplitude_map(frame, labels=CL, coordinate="q1")
    (mesh1,) = by_gid(q1, "amplitude")
    values1 = np.ma.masked_invalid(np.asarray(mesh1.get_array(), float).reshape(MU.size, LAM.size))
    np.testing.assert_allclose(
        values1.compressed(), ordered["amplitude_q1"].to_numpy().reshape(MU.size, LAM.size)[cycle]
    )
    assert q1.axes[1].get_ylabel() == CL.label("amplitude_q1")


def test_contour_theory_at_fixed_load():
    frame = results(lam=[2.5], mu=np.linspace(0.2, 2.0, 6), c=np.linspace(0.5, 2.0, 5))
    xs, ys = np.linspace(0.2, 2.0, 30), np.linspace(0.4, 2.1, 30)
    gx, gy = np.meshgrid(xs, ys)
    fig = plots.stability_map(
        frame, labels=ZL, theory=[Contour("mu", "c", xs, ys, lam_cr(gx, gy), 2.5, "boundary", gid="flutter_boundary")]
    )
    assert by_gid(fig, "flutter_boundary") and "boundary" in legend_texts(fig)
    assert "$\\lambda$ = 2.5" in fig.axes[0].get_title(loc="left")


def test_prediction_panel_for_a_second_quantity():
    frame = results(lam=LAM, q1_0=[0.01, 0.05, 0.1])
    lam = np.linspace(lam_cr(0.1), 6.0, 50)
    theory = [Curve({"lam": lam, "amplitude_q1": 0.1 * np.sqrt(lam - lam[0])}, "Hopf", "prediction", "hopf_prediction")]
    fig = plots.stability_map(frame, labels=ZL, theory=theory)
    map_ax, panel = fig.axes[0], fig.axes[1]
    assert map_ax.get_ylabel() == ZL.label("q1_0") and panel.get_ylabel() == "$\\max|q_{1}|$ [rad]"
    (curve,) = by_gid(fig, "hopf_prediction")
    assert curve.axes is panel  # not drawn on the initial-angle axis
    assert panel.get_xlabel() == ZL.label("lam") and by_gid(fig, "measured-amplitude_q1")


# --------------------------------------------------------------------------- 1-D charts


def lam_line(model=ZIEGLER, mu=0.5):
    return results(model, lam=np.linspace(0.5, 4.0, 15), mu=[mu])


def test_bifurcation_chart_coordinates_and_theory():
    lam = np.linspace(lam_cr(0.5), 4.0, 40)
    theory = [
        Curve({"lam": [lam_cr(0.5)]}, "flutter load", gid="flutter_load"),
        Curve({"lam": lam, "amplitude_q1": np.sqrt(lam - lam[0])}, "Hopf q1", "prediction", "hopf_prediction"),
        Curve({"lam": lam, "amplitude_q3": np.sqrt(lam - lam[0])}, "Hopf q3", "prediction", "hopf_prediction"),
    ]
    fig = plots.bifurcation_chart(lam_line(CHAIN), labels=CL, theory=theory)
    assert all(by_gid(fig, f"measured-q{i}") for i in (1, 2, 3))
    (load,) = by_gid(fig, "flutter_load")
    np.testing.assert_allclose(load.get_xdata(), lam_cr(0.5))
    assert len(by_gid(fig, "hopf_prediction")) == 2
    assert fig.axes[0].get_xlabel() == CL.label("lam") and fig.axes[0].get_ylabel() == "amplitude [rad]"
    one = plots.bifurcation_chart(lam_line(CHAIN), labels=CL, theory=theory, coordinates=["q3"])
    assert by_gid(one, "measured-q3") and not by_gid(one, "measured-q1")
    assert [c.get_label() for c in by_gid(one, "hopf_prediction")] == ["Hopf q3"]
    assert one.axes[0].get_ylabel() == CL.label("amplitude_q3")
    assert plots.bifurcation_chart(lam_line(), labels=ZL, log_y=True).axes[0].get_yscale() == "log"
    # flutter points hollow: the second cue on points
    handles = {h.get_label(): h for h in fig.axes[0].get_legend().legend_handles}
    assert handles["flutter"].get_markerfacecolor() == "white"


def test_growth_rate_and_line_chart():
    frame = lam_line()
    fig = plots.growth_rate_chart(
        frame, labels=ZL, theory=[Curve({"lam": [lam_cr(0.5)]}, "flutter load", gid="flutter_load")]
    )
    (abscissa,) = by_gid(fig, "linear_abscissa")
    np.testing.assert_allclose(abscissa.get_ydata(), frame.sort_values("lam")["linear_abscissa"])
    assert by_gid(fig, "flutter_load") and fig.axes[0].get_ylabel() == "rate [1/s]"
    period = plots.line_chart(frame, "period", labels=ZL)
    assert period.axes[0].get_ylabel() == "period $T$ [s]" and by_gid(period, "measured-period")


def test_damping_distribution_chart():
    beta = np.geomspace(0.1, 10.0, 9)
    lam_0 = np.linspace(1.2, 2.4, 9)
    fig = plots.damping_distribution_chart(beta, lam_0, UNDAMPED, {0.05: lam_0 + 0.01}, labels=ZL)
    ax = fig.axes[0]
    assert ax.get_xscale() == "log" and ax.get_xlabel() == ZL.label("beta")
    (curve,) = by_gid(fig, "finite_damping_boundary")
    (limit,) = by_gid(fig, "vanishing_damping_limit")
    assert curve.get_zorder() > limit.get_zorder() and curve.get_linestyle() != "-"  # never hidden under it
    lo, hi = ax.get_ylim()
    assert lo > 1.0 and hi < 2.6  # fitted to the curves, no empty half
    assert "flutter boundary at $\\mu$ = 0.05 s⁻¹" in legend_texts(fig)
    with pytest.raises(ValueError, match="beta"):
        plots.damping_distribution_chart(beta[:3], lam_0, UNDAMPED)


def test_bad_axes_rejected(lam_mu):
    with pytest.raises(ValueError, match="not swept.*swept axes: lam, mu"):
        plots.stability_map(lam_mu, x="beta", labels=ZL)
    with pytest.raises(ValueError, match="two swept axes"):
        plots.stability_map(lam_line(), labels=ZL)


# --------------------------------------------------------------------------- styles and saving


def test_paper_style_size_fonts_and_legend_below(lam_mu):
    with plots.plot_style("paper"):
        fig = plots.stability_map(lam_mu, labels=ZL, theory=boundary(lam_mu))
        assert tuple(fig.get_size_inches()) == pytest.approx((3.4, 3.6))
        assert plots.style_dpi() == 300
        assert fig.axes[0].get_legend() is None and len(fig.legends) == 1  # under the axes, not beside them
        assert fig.legends[0].get_texts()[0].get_fontsize() == pytest.approx(6.5)
    with pytest.raises(ValueError, match="default, paper"):
        plots.style_path("poster")


def test_save_figure_png_atomic(tmp_path: Path, lam_mu_map):
    target = tmp_path / "nested" / "dir" / "map.png"
    written = plots.save_figure(lam_mu_map, target, dpi=50)
    assert written == target and target.stat().st_size > 0
    image = imread(target)
    width, height = lam_mu_map.get_size_inches()
    assert image.shape[:2] == (round(height * 50), round(width * 50))
    assert sorted(p.name for p in target.parent.iterdir()) == ["map.png"]  # no temporary left
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600


def test_a_folder_without_room_for_the_temporary_names_the_figure(tmp_path: Path, lam_mu_map, monkeypatch):
    """mkstemp refused (a read-only file system; root ignores permission bits, so it is
    simulated): the OSError names the figure, not the random temporary (the CLI's line)."""
    import errno
    import tempfile

    def refused(prefix, suffix, dir):  # noqa: A002 (mkstemp's own keyword)
        raise OSError(errno.EROFS, "Read-only file system", str(Path(dir) / f"{prefix}x1y2z3{suffix}"))

    monkeypatch.setattr(tempfile, "mkstemp", refused)
    target = tmp_path / "map.png"
    with pytest.raises(OSError) as caught:
        plots.save_figure(lam_mu_map, target, dpi=50)
    assert caught.value.filename == str(target) and caught.value.errno == errno.EROFS
    assert list(tmp_path.iterdir()) == []


def test_save_figure_formats(tmp_path: Path, lam_mu_map):
    with pytest.raises(ValueError, match="png, svg, pdf"):
        plots.save_figure(lam_mu_map, tmp_path / "map.jpg")
    with pytest.raises(ValueError, match="png, svg, pdf"):
        plots.save_figure(lam_mu_map, tmp_path / "map.png", fmt="jpg")
    assert list(tmp_path.iterdir()) == []
    svg = plots.save_figure(lam_mu_map, tmp_path / "map", fmt="svg")
    assert svg.name == "map.svg" and svg.read_text().lstrip().startswith("<?xml")


# --------------------------------------------------------------------------- charts: model and theory plumbing


def test_model_of_config_and_legacy():
    assert charts.model_of({"model": {"name": "chain", "variant": "exact", "n_links": 3}}).key == "chain3-exact"
    assert charts.model_of({"solver": {"model": "exact"}}).key == "ziegler-exact"
    assert charts.model_of({}, results(lam=LAM[:2])).key == "ziegler-cubic"


def test_figures_for_lam_mu_with_references_and_cases():
    frame = results(lam=LAM, mu=MU)
    figures = charts.figures_for(frame, ZIEGLER, analysis=ClosedForm(ZIEGLER))
    assert set(figures) == {"stability", "amplitude"}
    stability = figures["stability"]
    (line,) = by_gid(stability, "flutter_boundary")
    assert np.all(np.asarray(line.get_ydata()) > 0)  # zero damping left out (the jump)
    np.testing.assert_allclose(line.get_xdata(), lam_cr(line.get_ydata()))
    (undamped,) = by_gid(stability, "undamped_load")
    np.testing.assert_allclose(undamped.get_xdata(), UNDAMPED)
    assert {a.get_label() for a in by_gid(stability, "paper_case")} == {"paper: stable", "paper: limit cycle"}
    assert not by_gid(figures["amplitude"], "undamped_load")


def test_figures_for_lam_c_has_no_reference_lines():
    frame = results(lam=LAM, c=np.geomspace(0.25, 4.0, 5), mu=[0.5])
    figures = charts.figures_for(frame, ZIEGLER, analysis=ClosedForm(ZIEGLER))
    stability = figures["stability"]
    assert by_gid(stability, "flutter_boundary")
    assert not by_gid(stability, "undamped_load") and not by_gid(stability, "vanishing_damping_limit")
    forced = charts.figures_for(frame, ZIEGLER, analysis=ClosedForm(ZIEGLER), references=True)["stability"]
    assert by_gid(forced, "undamped_load")


def test_figures_for_facets_beta_and_damping_chart():
    frame = results(lam=LAM[::2], beta=np.geomspace(0.1, 10, 5), mu=[0.05, 0.5])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # facets: no slice warning
        figures = charts.figures_for(frame, ZIEGLER, analysis=ClosedForm(ZIEGLER))
    assert {"stability-mu0.05", "stability-mu0.5", "amplitude-mu0.05", "amplitude-mu0.5", "damping"} <= set(figures)
    assert by_gid(figures["stability-mu0.5"], "vanishing_damping_limit")  # beta acts through damping
    one = charts.figures_for(frame, ZIEGLER, analysis=ClosedForm(ZIEGLER), at={"mu": 0.5}, column="growth_rate")
    assert list(one) == ["map-growth_rate"]


def test_figures_for_one_axis_and_hopf_panel():
    figures = charts.figures_for(lam_line(), ZIEGLER, analysis=ClosedForm(ZIEGLER))
    assert set(figures) == {"bifurcation", "growth"}
    assert len(by_gid(figures["bifurcation"], "hopf_prediction")) == 2
    assert by_gid(figures["growth"], "flutter_load") and not by_gid(figures["growth"], "hopf_prediction")
    q0 = charts.figures_for(results(lam=LAM, q1_0=[0.01, 0.05, 0.1]), ZIEGLER, analysis=ClosedForm(ZIEGLER))
    stability = q0["stability"]
    assert len(stability.axes) == 2 and by_gid(stability, "hopf_prediction")


@pytest.mark.filterwarnings("ignore:chain3-cubic.*not drawn")  # no theory: nothing to draw, said once
def test_figures_for_chain_without_theory():
    class NoTheory(charts.Analysis):
        def flutter_load(self, **fixed):
            return self._nan(fixed)

        def critical_load(self, **fixed):
            nan = self._nan(fixed)
            return nan, np.full(nan.shape, "none")

        vanishing_damping_load = flutter_load
        restabilising_load = flutter_load

        def hopf(self, **fixed):
            return None

    figures = charts.figures_for(results(CHAIN, lam=LAM, mu=MU), CHAIN, analysis=NoTheory(CHAIN))
    assert set(figures) == {"stability", "amplitude"}
    assert figures["stability"].axes[0].get_xlabel() == CL.label("lam")


# Self-weight beyond the springs (ziegler, kappa = beta = c = 1; closed forms from
# det(M0 s^2 + mu D s + K - gamma G - lam B), see tests/test_linear.py): divergence
# below lam = 5 - 3 gamma - 1/gamma, damped flutter boundary from Routh-Hurwitz.
def gravity_window(mu, gamma):
    lam_cr = (41 + 14 * mu**2 - 44 * gamma + 13 * gamma**2 - 35 * gamma * mu**2) / (7 * (4 - 3 * gamma))
    return 5.0 - 3.0 * gamma - 1.0 / gamma, lam_cr


@pytest.fixture()
def coarse(monkeypatch):
    for key, value in {"line_points": 24, "reference_points": 6, "contour_points": 8, "probe_points": 3}.items():
        monkeypatch.setitem(charts.FINE, key, value)


def test_gravity_draws_the_window_of_the_real_theory(coarse):
    """gamma = 0.3: q = 0 buckles under its own weight; the real theory draws the
    flutter boundary above the stable window and the restabilising (divergence)
    boundary below it, both at their closed forms, and says nothing else."""
    frame = results(lam=LAM, mu=MU)
    frame["gamma"] = 0.3
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        stability = charts.figures_for(frame, ZIEGLER)["stability"]
    (flutter,) = by_gid(stability, "flutter_boundary")
    (divergence,) = by_gid(stability, "divergence_boundary")
    mu = np.asarray(flutter.get_ydata())
    lam_stable, lam_cr = gravity_window(mu, 0.3)
    np.testing.assert_allclose(flutter.get_xdata(), lam_cr, rtol=1e-9)
    np.testing.assert_allclose(divergence.get_xdata(), lam_stable, rtol=1e-9)
    assert {"linear flutter boundary", charts.RESTABILISING_LABEL} <= set(legend_texts(stability))
    line = lam_line()
    line["gamma"] = 0.3
    growth = charts.figures_for(line, ZIEGLER)["growth"]  # 1-D along lam: vertical lines at both ends
    (divergence,) = by_gid(growth, "divergence_boundary")
    (flutter,) = by_gid(growth, "flutter_load")
    np.testing.assert_allclose([divergence.get_xdata()[0], flutter.get_xdata()[0]], gravity_window(0.5, 0.3))


def test_never_stable_draws_no_boundary_and_says_why(coarse):
    """gamma = 0.6: q = 0 is stable at no load (mu (2 - 5 gamma) < 0): no line, no
    legend entry for it, and a warning that says so (not a wrong reason)."""
    frame = results(lam=LAM, mu=MU)
    frame["gamma"] = 0.6
    with pytest.warns(UserWarning, match="linear stability boundary not drawn: q = 0 is unstable at every lam"):
        stability = charts.figures_for(frame, ZIEGLER)["stability"]
    assert not by_gid(stability, "flutter_boundary") and not by_gid(stability, "divergence_boundary")
    assert not any("boundary" in text for text in legend_texts(stability))


def test_undamped_table_references_use_the_default_damping_direction(coarse):
    """mu = 0 fixed over a lam-gamma map: the vanishing-damping reference is the limit
    along mu (no 'damping direction must not be zero' warning)."""
    analysis = charts.Analysis(ZIEGLER)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lam_0 = analysis.vanishing_damping_load(mu=0.0, gamma=np.array([0.0]))
    assert lam_0[0] == pytest.approx(LAM_0, rel=1e-8)


def test_a_curve_with_no_finite_point_has_no_legend_entry(lam_mu):
    nan = Curve({"lam": [np.nan, np.nan], "mu": [0.1, 0.2]}, "nothing here", gid="flutter_boundary")
    fig = plots.stability_map(lam_mu, labels=ZL, theory=[nan])
    assert "nothing here" not in legend_texts(fig) and not by_gid(fig, "flutter_boundary")


def test_fine_points_stay_within_the_allowed_range():
    """A chart's limits reach beyond a grid that ends at a bound: the theory is
    evaluated up to the bound, not past it (tip_mass <= 1e6)."""
    spec = CHAIN.spec("tip_mass")
    points = charts._fine(CHAIN, "tip_mass", 10.0, 1.00334e6, True, 5)
    assert points[-1] == spec.upper and points.size == 5 and all(spec.admits(float(v)) for v in points)
    assert charts._fine(CHAIN, "tip_mass", 2e6, 3e6, True, 5).size == 0
    np.testing.assert_allclose(charts._fine(ZIEGLER, "mu", -0.1, 2.0, False, 4), np.linspace(0, 2, 5)[1:])


def test_plot_cli_prints_chart_notes_as_one_line(tmp_path, coarse, capsys):
    """`pipeline plot` turns the charts' warnings into one clean line on stderr."""
    from pipeline.cli import main
    from pipeline.study import store

    frame = results(lam=np.array([1.0, 2.0]), mu=np.array([0.1, 2.0]))
    frame["gamma"] = 0.6
    path = tmp_path / "g.parquet"
    grid = {"lam": {"values": [1.0, 2.0]}, "mu": {"values": [0.1, 2.0]}}
    store.write_results(frame, path, {"study": "g", "model": {"name": "ziegler"}, "grid": grid,
                                      "parameters": {"gamma": 0.6}})  # fmt: skip
    assert main(["plot", str(path), "--format", "svg", "--dpi", "30"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err and all(line.startswith("pipeline plot: note: ziegler-cubic: ") for line in err)
    assert not any("Warning" in line or "charts.py" in line for line in err)


# --------------------------------------------------------------------------- trajectory


@pytest.mark.parametrize("n", [1, 2, 3, 7])
def test_trajectory_frame_and_figure(n):
    t = np.linspace(0.0, 10.0, 200)
    y = np.column_stack([0.01 * np.sin(t + k) for k in range(2 * n)])
    frame = trajectory_frame(
        t,
        y,
        model={"name": "chain", "variant": "cubic", "n_links": n},
        parameters={"lam": 1.0, "mu": 0.1},
        initial={"q1_0": 0.01},
    )
    assert list(frame.columns) == ["t", *(f"q{i}" for i in range(1, n + 1)), *(f"v{i}" for i in range(1, n + 1))]
    np.testing.assert_array_equal(frame[f"v{n}"], y[:, 2 * n - 1])
    assert frame.attrs["parameters"] == {"lam": 1.0, "mu": 0.1} and frame.attrs["units"]["v1"] == "rad/s"
    fig = trajectory_figure(frame, "title")
    phases = phase_coordinates(n)
    assert len(fig.axes) == 2 + len(phases) and len(phases) <= 3
    assert fig.legends and not any(ax.get_legend() for ax in fig.axes)  # one legend, outside the panels
    fig.canvas.draw()
    for ax in fig.axes:  # tick labels do not run into each other
        boxes = [t.get_window_extent() for t in ax.get_xticklabels() if t.get_text()]
        assert all(a.x1 <= b.x0 for a, b in zip(boxes, boxes[1:], strict=False))


def test_trajectory_parquet_keeps_metadata(tmp_path):
    frame = trajectory_frame(np.arange(3.0), np.zeros((3, 4)), model="ziegler-cubic", parameters={"lam": 4.0})
    frame.to_parquet(tmp_path / "t.parquet")
    back = pd.read_parquet(tmp_path / "t.parquet")
    assert back.attrs["model"] == "ziegler-cubic" and back.attrs["parameters"] == {"lam": 4.0}


def test_write_charts_end_to_end(tmp_path, monkeypatch):
    """A results file with a model section -> the model back, real theory, files written."""
    store = pytest.importorskip("pipeline.study.store")
    for key, value in {"line_points": 40, "reference_points": 8, "contour_points": 8}.items():
        monkeypatch.setitem(charts.FINE, key, value)
    frame = results(lam=np.array([1.0, 2.0, 4.0]), mu=np.array([0.1, 2.0]))
    path = tmp_path / "smoke.parquet"
    store.write_results(
        frame,
        path,
        {
            "study": "smoke",
            "model": {"name": "ziegler", "variant": "cubic"},
            "grid": {"lam": {"values": [1.0, 2.0, 4.0]}, "mu": {"values": [0.1, 2.0]}},
        },
    )
    written = charts.write_charts(path, style="paper", fmt="svg", dpi=72)
    assert [p.name for p in written] == ["smoke-stability.svg", "smoke-amplitude.svg"]
    assert all(p.stat().st_size > 0 for p in written)
    big = charts.write_charts(path, folder=tmp_path / "figs", figsize=(5.0, 3.0), dpi=40)
    assert imread(big[0]).shape[:2] == (120, 200)


def test_convergence_chart_draws_each_series_and_its_limit():
    fig = plots.convergence_chart(
        [2, 5, 10, 40], {"a": [1.0, 2.0, 2.5, 2.9], "b": [0.5, None, 1.0, 1.2]}, {"a": (3.0, 0.05)}
    )
    ax = fig.axes[0]
    assert ax.get_xscale() == "log"
    lines = {line.get_label(): line for line in ax.get_lines()}
    assert {"a", "b", "a: limit 3 ± 0.05"} <= set(lines)
    np.testing.assert_allclose(lines["a: limit 3 ± 0.05"].get_ydata(), [3.0, 3.0])
    assert np.isnan(lines["b"].get_ydata()[1])  # a missing value is a gap, not a zero
    with pytest.raises(ValueError, match="2 values for 4 points"):
        plots.convergence_chart([2, 5, 10, 40], {"c": [1.0, 2.0]})
