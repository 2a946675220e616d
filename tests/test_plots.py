"""Tests of pipeline.report.plots: the artist tree of each chart (not pixels) against the
closed forms of shared/model.md, and atomic figure saving."""

from __future__ import annotations

import math
import os
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.image import imread

from pipeline.report import plots
from pipeline.models.legacy import PAPER_INITIAL, PAPER_PARAMETERS
from pipeline.study.store import COLUMNS, to_frame

LAM_0 = 41.0 / 28.0  # vanishing-damping flutter load, kappa = beta = 1, gamma = 0
UNDAMPED = 3.5 - math.sqrt(2.0)  # undamped flutter load


def lam_cr(mu: np.ndarray, c: float = 1.0) -> np.ndarray:
    """Routh-Hurwitz closed form of model.md (an independent reference)."""
    return LAM_0 + np.asarray(mu) ** 2 / (2.0 * c)


def results(**axes: np.ndarray) -> object:
    """A synthetic results frame on the full grid of ``axes`` (others: paper values),
    every column of COLUMNS filled; labels from the closed-form boundary."""
    names = list(axes)
    mesh = np.meshgrid(*(np.asarray(axes[n], float) for n in names), indexing="ij")
    n = mesh[0].size if mesh else 1
    values = {**PAPER_PARAMETERS, **PAPER_INITIAL}
    columns: dict[str, np.ndarray] = {name: np.full(n, float(v)) for name, v in values.items()}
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
    near = np.abs(lam - critical) < 0.05
    label = np.where(near, "undetermined", label)
    cycle = label == "limit_cycle"
    amp = np.where(cycle, 0.1 * np.sqrt(np.clip(lam - critical, 0, None)), np.where(label == "stable", 1e-9, 5.0))
    columns.update(
        point=np.arange(n),
        model=np.full(n, "cubic"),
        label=label,
        amplitude_q1=amp,
        amplitude_q2=1.6 * amp,
        growth_rate=np.where(cycle, 0.0, 0.05 * (lam - critical)),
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
        linear_abscissa=0.05 * (lam - critical),
        linear_label=np.where(
            mu == 0, np.where(unstable, "flutter", "neutral"), np.where(unstable, "flutter", "stable")
        ),
        inferred=np.zeros(n, dtype=bool),
    )
    assert set(columns) == set(COLUMNS)
    return to_frame(columns)


LAM = np.linspace(0.5, 6.0, 12)
MU = np.linspace(0.0, 2.1, 8)


@pytest.fixture(scope="module", autouse=True)
def coarse_theory():
    """Fewer fine-theory points than the charts' defaults, to keep the tests fast
    (flutter_load costs ~1 ms per point); lam_mu_map uses the defaults."""
    with pytest.MonkeyPatch.context() as patch:
        for key, value in {"line_points": 100, "contour_points": 16, "reference_points": 30}.items():
            patch.setitem(plots.FINE, key, value)
        yield


@pytest.fixture(scope="module")
def lam_mu():
    return results(lam=LAM, mu=MU)


@pytest.fixture(scope="module")
def lam_mu_map(lam_mu):
    with pytest.MonkeyPatch.context() as patch:
        patch.setitem(plots.FINE, "line_points", 400)
        return plots.stability_map(lam_mu)


def by_gid(fig: Figure, gid: str) -> list:
    return [a for a in fig.findobj() if a.get_gid() == gid]


def legend_texts(fig: Figure) -> list[str]:
    return [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]


def test_flutter_boundary_matches_closed_form(lam_mu_map):
    ax = lam_mu_map.axes[0]
    assert ax.get_xlabel() == plots.AXIS_LABELS["lam"] and ax.get_ylabel() == plots.AXIS_LABELS["mu"]
    (line,) = by_gid(lam_mu_map, "flutter_boundary")
    lam, mu = np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)
    assert mu.size == 400 and np.all(mu > 0)  # computed finely, mu = 0 (the jump) excluded
    assert mu.max() > MU.max() and lam.max() > lam_cr(MU.max())  # spans the plotted range
    np.testing.assert_allclose(lam, lam_cr(mu), rtol=0, atol=1e-8)
    assert line.get_label() == "linear flutter boundary"


def test_legend_labels_and_reference_lines(lam_mu, lam_mu_map):
    texts = legend_texts(lam_mu_map)
    for name in set(lam_mu["label"].astype(str)):
        assert name in texts
    assert "linear flutter boundary" in texts
    (undamped,) = by_gid(lam_mu_map, "undamped_load")
    np.testing.assert_allclose(undamped.get_xdata(), UNDAMPED, atol=1e-9)
    assert f"undamped λ = {UNDAMPED:.4g}" in texts
    (vanishing,) = by_gid(lam_mu_map, "vanishing_damping_limit")
    np.testing.assert_allclose(vanishing.get_xdata(), LAM_0, atol=1e-6)
    assert not by_gid(lam_mu_map, "inferred")


def test_label_colours_fixed_and_cells_coloured(lam_mu, lam_mu_map):
    assert set(plots.LABEL_COLOURS) == set(plots.LABELS)
    assert len(set(plots.LABEL_COLOURS.values())) == len(plots.LABELS)
    (mesh,) = by_gid(lam_mu_map, "labels")
    codes = np.asarray(mesh.get_array()).reshape(MU.size, LAM.size)
    expected = lam_mu.sort_values(["mu", "lam"])["label"].astype(str).to_numpy().reshape(MU.size, LAM.size)
    assert np.all(np.asarray(plots.LABELS)[codes.astype(int)] == expected)
    title = lam_mu_map.axes[0].get_title()
    assert "cubic model" in title and "q₁(0) = 0.01 rad" in title and "κ = 1" in title


def test_paper_markers_in_and_out_of_range(lam_mu_map):
    markers = {a.get_label(): (a.get_xdata()[0], a.get_ydata()[0]) for a in by_gid(lam_mu_map, "paper_case")}
    assert markers == {"paper: stable": (1.0, 0.1), "paper: limit cycle": (4.0, 2.0)}
    narrow = plots.stability_map(results(lam=np.linspace(0.5, 3.0, 6), mu=np.linspace(0.5, 2.5, 5)))
    assert [a.get_label() for a in by_gid(narrow, "paper_case")] == []  # lam 4 and mu 0.1 both outside
    upper = plots.stability_map(results(lam=np.linspace(2.0, 6.0, 6), mu=np.linspace(1.0, 3.0, 5)))
    assert [a.get_label() for a in by_gid(upper, "paper_case")] == ["paper: limit cycle"]


def test_transposed_axes_boundary_on_y():
    fig = plots.stability_map(results(lam=LAM, mu=MU), x="mu", y="lam")
    (line,) = by_gid(fig, "flutter_boundary")
    np.testing.assert_allclose(line.get_ydata(), lam_cr(np.asarray(line.get_xdata())), atol=1e-8)
    (undamped,) = by_gid(fig, "undamped_load")
    np.testing.assert_allclose(undamped.get_ydata(), UNDAMPED, atol=1e-9)


def test_log_axis_for_geometric_grid():
    mu = np.geomspace(0.01, 3.0, 7)
    fig = plots.stability_map(results(lam=LAM, mu=mu))
    ax = fig.axes[0]
    assert ax.get_yscale() == "log" and ax.get_xscale() == "linear"
    lo, hi = ax.get_ylim()
    ratio = mu[1] / mu[0]
    np.testing.assert_allclose([lo, hi], [mu[0] / math.sqrt(ratio), mu[-1] * math.sqrt(ratio)], rtol=1e-9)
    (line,) = by_gid(fig, "flutter_boundary")
    np.testing.assert_allclose(line.get_xdata(), lam_cr(np.asarray(line.get_ydata())), atol=1e-8)
    assert plots.stability_map(results(lam=LAM, mu=MU)).axes[0].get_yscale() == "linear"


def test_inferred_cells_hatched():
    frame = results(lam=LAM, mu=MU)
    frame.loc[frame.index[:5], "inferred"] = True
    fig = plots.stability_map(frame)
    (hatch,) = by_gid(fig, "inferred")
    assert len(hatch.get_paths()) == 5 and hatch.get_hatch() == "///"
    assert "inferred (refinement)" in legend_texts(fig)


def test_initial_value_axis_gives_straight_boundary():
    fig = plots.stability_map(results(lam=LAM, q1_0=[0.01, 0.05, 0.1]))
    (line,) = by_gid(fig, "flutter_boundary")
    np.testing.assert_allclose(line.get_xdata(), lam_cr(PAPER_PARAMETERS["mu"]), atol=1e-8)
    assert plots.AXIS_LABELS["q1_0"] == fig.axes[0].get_ylabel()
    assert "paper_case" not in {a.get_gid() for a in fig.findobj()}


def test_fixed_lam_contour():
    lam = 2.5
    fig = plots.stability_map(results(lam=[lam], mu=np.linspace(0.2, 2.0, 6), c=np.linspace(0.5, 2.0, 5)))
    lines = by_gid(fig, "flutter_boundary")
    assert lines and "λ = 2.5" in fig.axes[0].get_title()
    mu = np.concatenate([line.get_xdata() for line in lines])
    c = np.concatenate([line.get_ydata() for line in lines])
    np.testing.assert_allclose(lam_cr(mu, c), lam, atol=0.05)  # linear interpolation on a 16 x 16 grid
    assert not by_gid(fig, "undamped_load") and not by_gid(fig, "paper_case")


def test_more_than_two_axes_selects_first_values():
    frame = results(lam=LAM[::2], mu=MU[::2], c=[1.0, 2.0])
    charts = plots.charts_for(frame)
    assert list(charts) == ["stability"]
    title = charts["stability"].axes[0].get_title()
    assert "c = 1 1/s² (first of 2)" in title
    (line,) = by_gid(charts["stability"], "flutter_boundary")
    np.testing.assert_allclose(line.get_xdata(), lam_cr(np.asarray(line.get_ydata()), 1.0), atol=1e-8)


def test_amplitude_map(lam_mu):
    fig = plots.amplitude_map(lam_mu)
    (mesh,) = by_gid(fig, "amplitude")
    values = np.ma.masked_invalid(np.asarray(mesh.get_array(), float).reshape(MU.size, LAM.size))
    ordered = lam_mu.sort_values(["mu", "lam"])
    cycle = (ordered["label"].astype(str) == "limit_cycle").to_numpy().reshape(MU.size, LAM.size)
    assert np.array_equal(~np.ma.getmaskarray(values), cycle)
    expected = np.fmax(ordered["amplitude_q1"], ordered["amplitude_q2"]).to_numpy().reshape(MU.size, LAM.size)
    np.testing.assert_allclose(values.compressed(), expected[cycle])
    assert len(fig.axes) == 2 and "(rad)" in fig.axes[1].get_ylabel()  # the colorbar
    assert len(by_gid(fig, "flutter_boundary")) == 1


def lam_line(mu: float = 0.5):
    return results(lam=np.linspace(0.5, 4.0, 15), mu=[mu])


def test_bifurcation_chart_flutter_load_and_hopf_degrades(monkeypatch):
    monkeypatch.setitem(sys.modules, "pipeline.analysis.hopf", None)  # import fails
    fig = plots.bifurcation_chart(lam_line(0.5))
    (line,) = by_gid(fig, "flutter_load")
    np.testing.assert_allclose(line.get_xdata(), lam_cr(0.5), atol=1e-8)
    assert not by_gid(fig, "hopf_prediction")
    assert by_gid(fig, "measured_q1") and by_gid(fig, "measured_q2")
    assert fig.axes[0].get_xlabel() == plots.AXIS_LABELS["lam"]
    assert fig.axes[0].get_yscale() == "linear"  # the usual bifurcation diagram: the sqrt branch shows
    assert plots.bifurcation_chart(lam_line(0.5), log_y=True).axes[0].get_yscale() == "log"


def test_bifurcation_chart_hopf_curves(monkeypatch):
    class Point:
        lam_cr = float(lam_cr(0.5))
        type = "supercritical"

        def predicted_amplitude(self, lam):
            root = np.sqrt(np.maximum(np.asarray(lam) - self.lam_cr, 0.0))
            return 0.1 * root, 0.16 * root

    seen = {}

    def hopf_point(mu, c, kappa, beta, gamma, model):
        seen.update(mu=mu, model=model)
        return Point()

    monkeypatch.setitem(sys.modules, "pipeline.analysis.hopf", types.SimpleNamespace(hopf_point=hopf_point))
    fig = plots.bifurcation_chart(lam_line(0.5))
    curves = by_gid(fig, "hopf_prediction")
    assert len(curves) == 2 and seen == {"mu": 0.5, "model": "cubic"}
    x, y = np.asarray(curves[0].get_xdata()), np.asarray(curves[0].get_ydata())
    assert x[0] == Point.lam_cr and x[-1] == 4.0
    np.testing.assert_allclose(y, 0.1 * np.sqrt(x - Point.lam_cr))
    assert [c.get_label() for c in curves] == [
        "Hopf prediction q₁ (supercritical)",
        "Hopf prediction q₂ (supercritical)",
    ]
    assert not by_gid(plots.bifurcation_chart(lam_line(0.5), hopf=False), "hopf_prediction")

    def refuses(*args):
        raise ValueError("no Hopf point")

    monkeypatch.setitem(sys.modules, "pipeline.analysis.hopf", types.SimpleNamespace(hopf_point=refuses))
    assert not by_gid(plots.bifurcation_chart(lam_line(0.5)), "hopf_prediction")


def test_bifurcation_chart_with_real_hopf_module():
    hopf = pytest.importorskip("pipeline.analysis.hopf")
    point = hopf.hopf_point(0.5, 1.0, 1.0, 1.0, 0.0, "cubic")
    curves = by_gid(plots.bifurcation_chart(lam_line(0.5)), "hopf_prediction")
    if point.type != "supercritical":
        assert curves == []
        return
    assert len(curves) == 2
    x = np.asarray(curves[0].get_xdata())
    np.testing.assert_allclose(x[0], lam_cr(0.5), atol=1e-8)
    np.testing.assert_allclose(curves[0].get_ydata(), point.predicted_amplitude(x)[0])


def test_growth_rate_chart():
    frame = lam_line(0.5)
    fig = plots.growth_rate_chart(frame)
    (abscissa,) = by_gid(fig, "linear_abscissa")
    np.testing.assert_allclose(abscissa.get_ydata(), frame.sort_values("lam")["linear_abscissa"])
    (line,) = by_gid(fig, "flutter_load")
    np.testing.assert_allclose(line.get_xdata(), lam_cr(0.5), atol=1e-8)


def test_damping_distribution_chart():
    beta = np.geomspace(0.1, 10.0, 9)
    lam_0 = np.linspace(1.2, 2.4, 9)
    fig = plots.damping_distribution_chart(beta, lam_0, UNDAMPED, {0.5: lam_0 + 0.1})
    ax = fig.axes[0]
    assert ax.get_xscale() == "log"
    (undamped,) = by_gid(fig, "undamped_load")
    np.testing.assert_allclose(undamped.get_ydata(), UNDAMPED)
    assert by_gid(fig, "destabilising") and by_gid(fig, "stabilising") and by_gid(fig, "finite_mu_boundary")
    with pytest.raises(ValueError, match="beta"):
        plots.damping_distribution_chart(beta[:3], lam_0, UNDAMPED)


def test_charts_for_keys(lam_mu):
    assert set(plots.charts_for(lam_mu)) == {"stability", "amplitude"}
    assert set(plots.charts_for(lam_line())) == {"bifurcation", "growth"}
    assert plots.charts_for(results(lam=[1.0])) == {}


def test_bad_axes_rejected(lam_mu):
    with pytest.raises(ValueError, match="not swept.*swept axes: lam, mu"):
        plots.stability_map(lam_mu, x="beta")
    with pytest.raises(ValueError, match="two swept axes"):
        plots.stability_map(lam_line())


def test_save_figure_png_atomic(tmp_path: Path, lam_mu_map):
    target = tmp_path / "nested" / "dir" / "map.png"
    written = plots.save_figure(lam_mu_map, target)
    assert written == target and target.stat().st_size > 0
    image = imread(target)
    width, height = lam_mu_map.get_size_inches()
    assert image.shape[:2] == (round(height * plots.SAVE_DPI), round(width * plots.SAVE_DPI))
    assert sorted(p.name for p in target.parent.iterdir()) == ["map.png"]  # no temporary left
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600


def test_save_figure_formats(tmp_path: Path, lam_mu_map):
    with pytest.raises(ValueError, match="png, svg, pdf"):
        plots.save_figure(lam_mu_map, tmp_path / "map.jpg")
    with pytest.raises(ValueError, match="png, svg, pdf"):
        plots.save_figure(lam_mu_map, tmp_path / "map.png", fmt="jpg")
    assert list(tmp_path.iterdir()) == []
    svg = plots.save_figure(lam_mu_map, tmp_path / "map", fmt="svg")
    assert svg.name == "map.svg" and svg.read_text().lstrip().startswith("<?xml")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.svg"]
