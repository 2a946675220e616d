"""Reproduce Herrmann and Jong's damped-versus-undamped critical-load ratio.

Two independent ways:

* linear: lam_cr at mu = 0 (the Krein collision) and the limit of lam_cr(mu) along
  a decreasing sequence of mu (``pipeline.analysis.linear.vanishing_damping_load``);
* simulation: a sweep over lam at mu = 0 and one at a small mu; each critical load is
  located between grid points from the measured envelope growth rates. Damped, the
  growth rate crosses zero linearly and its zero is interpolated. Undamped, it grows
  like sqrt(lam - lam_cr) above onset (a square-root branch point), so the zero of
  growth_rate^2, which is linear in lam, is fitted on the first growing points.

The reference values are the closed forms of model.md: 7/2 - sqrt 2, 41/28, ratio.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from pipeline.study.config import ConfigError, SweepConfig, config_from_dict
from pipeline.analysis.linear import flutter_load, vanishing_damping_load
from pipeline.study.store import write_atomic_bytes
from pipeline.study.sweep import run_sweep

REFERENCE = {
    "undamped": 3.5 - math.sqrt(2.0),
    "damped_limit": 41.0 / 28.0,
    "ratio": (41.0 / 28.0) / (3.5 - math.sqrt(2.0)),
}
SECTIONS = ("undamped", "damped", "tolerance")
#: Growing points fitted for the undamped square-root onset.
ONSET_POINTS = 4
#: Largest settled amplitude (rad) of a run that still counts as linear.
LINEAR_AMPLITUDE = 1e-2


def load_verify_config(path: Path) -> tuple[SweepConfig, SweepConfig, dict[str, float]]:
    """The two sweep configs and the tolerances of a Herrmann-Jong file."""
    source = str(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except OSError as err:
        raise ConfigError(source, "<file>", f"cannot be read ({err.strerror})", "a readable YAML file") from None
    except yaml.YAMLError as err:
        raise ConfigError(source, "<file>", f"is not valid YAML ({err})", "a YAML mapping") from None
    if not isinstance(raw, dict) or set(raw) != set(SECTIONS):
        found = sorted(raw) if isinstance(raw, dict) else type(raw).__name__
        raise ConfigError(source, "<top level>", f"has {found}", "exactly the sections " + ", ".join(SECTIONS))
    configs = []
    for section in ("undamped", "damped"):
        try:
            configs.append(config_from_dict(raw[section], source=source))
        except ConfigError as err:
            raise ConfigError(err.source, f"{section}.{err.key}", err.problem, err.allowed) from None
    tolerance = raw["tolerance"]
    if not isinstance(tolerance, dict) or set(tolerance) != {"linear", "simulation"}:
        raise ConfigError(source, "tolerance", f"is {tolerance!r}", "a mapping with linear and simulation")
    for key, value in tolerance.items():
        if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value < 1:
            raise ConfigError(source, f"tolerance.{key}", f"is {value!r}", "a number in (0, 1)")
    return configs[0], configs[1], {k: float(v) for k, v in tolerance.items()}


def damped_crossing(frame: pd.DataFrame) -> float:
    """The load where the measured growth rate first turns from negative to
    positive, linearly interpolated between the two grid points around it."""
    rows = frame.sort_values("lam")
    lam, growth = rows["lam"].to_numpy(), rows["growth_rate"].to_numpy()
    ok = np.isfinite(growth)
    lam, growth = lam[ok], growth[ok]
    turn = np.flatnonzero((growth[:-1] < 0) & (growth[1:] >= 0))
    if turn.size == 0:
        raise RuntimeError("the damped sweep never changes from decay to growth: widen its lam range")
    i = turn[0]
    return float(lam[i] - growth[i] * (lam[i + 1] - lam[i]) / (growth[i + 1] - growth[i]))


def undamped_onset(frame: pd.DataFrame) -> float:
    """The flutter onset at mu = 0: the zero of a straight-line fit of growth_rate^2
    against lam over the first ONSET_POINTS runs that grow (resolved growth, still
    linear in amplitude)."""
    rows = frame.sort_values("lam")
    growth = rows["growth_rate"].to_numpy()
    resolved = growth * rows["settled_duration"].to_numpy() >= math.log(2.0)
    linear = (rows["settled_amplitude"].to_numpy() < LINEAR_AMPLITUDE) & ~np.isfinite(rows["escape_time"].to_numpy())
    usable = resolved & linear
    if not usable.any():
        raise RuntimeError("no growing linear run at mu = 0: widen the lam grid or lengthen the runs")
    # The first growing run and those right after it: a run far above onset that
    # grew into the nonlinear range and came back small must not enter the fit.
    start = int(np.argmax(usable))
    stop = start + int(np.argmin(np.append(usable[start:], False)))
    first = np.arange(start, min(stop, start + ONSET_POINTS))
    if first.size < 2:
        raise RuntimeError("fewer than two consecutive growing linear runs at mu = 0: refine the lam grid")
    slope, intercept = np.polyfit(rows["lam"].to_numpy()[first], growth[first] ** 2, 1)
    return float(-intercept / slope)


def _relative(value: float, reference: float) -> float:
    return abs(value - reference) / abs(reference)


def herrmann_jong(config_path: Path, out: Path | None = None, progress: bool = False) -> dict:
    """Run the check; returns the report (and writes it as JSON to ``out``)."""
    undamped_cfg, damped_cfg, tolerance = load_verify_config(config_path)
    mu_sequence = [0.1 * 2.0**-k for k in range(6)]
    linear = {
        "undamped": float(flutter_load(0.0)[0]),
        "damped_limit": float(vanishing_damping_load()[0]),
        "mu_sequence": mu_sequence,
        "lam_cr_sequence": [float(v) for v in flutter_load(np.array(mu_sequence))],
    }
    linear["ratio"] = linear["damped_limit"] / linear["undamped"]
    undamped = run_sweep(undamped_cfg, progress=progress)
    damped = run_sweep(damped_cfg, progress=progress)
    mu_small = float(damped_cfg.fixed["mu"])
    simulation = {
        "undamped": undamped_onset(undamped.frame),
        "damped": damped_crossing(damped.frame),
        "damped_mu": mu_small,
        "damped_linear": float(flutter_load(mu_small)[0]),
    }
    simulation["ratio"] = simulation["damped"] / simulation["undamped"]
    errors = {
        "linear_undamped": _relative(linear["undamped"], REFERENCE["undamped"]),
        "linear_damped_limit": _relative(linear["damped_limit"], REFERENCE["damped_limit"]),
        "linear_ratio": _relative(linear["ratio"], REFERENCE["ratio"]),
        "simulation_undamped": _relative(simulation["undamped"], REFERENCE["undamped"]),
        "simulation_damped": _relative(simulation["damped"], REFERENCE["damped_limit"]),
        "simulation_ratio": _relative(simulation["ratio"], REFERENCE["ratio"]),
    }
    passed = errors["linear_ratio"] <= tolerance["linear"] and errors["simulation_ratio"] <= tolerance["simulation"]
    report = {
        "linear": linear,
        "simulation": simulation,
        "reference": REFERENCE,
        "relative_error": errors,
        "tolerance": tolerance,
        "passed": bool(passed),
    }
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        write_atomic_bytes(out, (json.dumps(report, indent=2) + "\n").encode())
    return report


def report_lines(report: dict) -> list[str]:
    """The report as text lines for the terminal."""
    lin, sim, ref, err = report["linear"], report["simulation"], report["reference"], report["relative_error"]
    return [
        "Herrmann-Jong: damped vs undamped critical follower load",
        f"{'':24}{'undamped':>14}{'damped (mu->0)':>16}{'ratio':>12}",
        f"{'reference (model.md)':24}{ref['undamped']:14.9f}{ref['damped_limit']:16.9f}{ref['ratio']:12.8f}",
        f"{'linear (eigenvalues)':24}{lin['undamped']:14.9f}{lin['damped_limit']:16.9f}{lin['ratio']:12.8f}",
        f"{'  relative error':24}{err['linear_undamped']:14.2e}{err['linear_damped_limit']:16.2e}"
        f"{err['linear_ratio']:12.2e}",
        f"{'simulation (RK4)':24}{sim['undamped']:14.9f}{sim['damped']:16.9f}{sim['ratio']:12.8f}",
        f"{'  relative error':24}{err['simulation_undamped']:14.2e}{err['simulation_damped']:16.2e}"
        f"{err['simulation_ratio']:12.2e}",
        f"(simulated damped load at mu = {sim['damped_mu']:g}; its linear value is {sim['damped_linear']:.9f})",
        f"tolerances: linear {report['tolerance']['linear']:g}, simulation {report['tolerance']['simulation']:g}"
        f" -> {'PASSED' if report['passed'] else 'FAILED'}",
    ]
