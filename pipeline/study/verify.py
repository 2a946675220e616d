"""Reproduce classical results: Herrmann and Jong's ratio (two bars), Beck's column (the chain).

``herrmann_jong``: the damped-versus-undamped critical-load ratio of the two-bar
column, two independent ways:

* linear: lam_cr at mu = 0 (the Krein collision) and the limit of lam_cr(mu) along
  a decreasing sequence of mu (``pipeline.analysis.linear.vanishing_damping_load``);
* simulation: a sweep over lam at mu = 0 and one at a small mu; each critical load is
  located between grid points from the measured envelope growth rates. Damped, the
  growth rate crosses zero linearly and its zero is interpolated. Undamped, it grows
  like sqrt(lam - lam_cr) above onset (a square-root branch point), so the zero of
  growth_rate^2, which is linear in lam, is fitted on the first growing points.

The reference values are the closed forms of model.md: 7/2 - sqrt 2, 41/28, ratio.

``beck``: the follower chain's load p_N = N^2 lam_N as N grows
(``pipeline.analysis.beck``): its limit by Richardson extrapolation in 1/N against
Beck's 20.05 EI/L^2, the same with vanishing joint damping against the value known
for Beck's column with vanishing Kelvin-Voigt (internal) damping, 10.94, and the
undamped onset of one chain (N = BECK_CHECK['simulated_n']) also from a simulated
lam sweep, located as in the Herrmann-Jong check.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from pipeline.analysis.beck import BECK_LOAD, beck_study
from pipeline.analysis.linear import flutter_load, vanishing_damping_load
from pipeline.study.config import ConfigError, SweepConfig, config_from_dict, load_yaml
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


#: The Herrmann-Jong check's sweeps, relative to the repository (or the working directory).
HJ_CONFIG = Path("configs") / "herrmann_jong.yaml"
#: The repository (source tree) this package lives in: pipeline/study/verify.py -> ../..
REPOSITORY = Path(__file__).resolve().parents[2]


def config_path(given: str | os.PathLike | None = None, default: Path = HJ_CONFIG) -> Path:
    """The check's config file: ``given`` as it is (relative to the working directory),
    else ``default`` from the working directory if it is there, else from the
    repository the package lives in, so ``verify herrmann-jong`` runs from any
    directory. A file found nowhere is returned as given (loading it reports it)."""
    if given is not None:
        return Path(given)
    for candidate in (default, REPOSITORY / default):
        if candidate.is_file():
            return candidate
    return default


def load_verify_config(path: Path) -> tuple[SweepConfig, SweepConfig, dict[str, float]]:
    """The two sweep configs and the tolerances of a Herrmann-Jong file."""
    source = str(path)
    try:
        raw = load_yaml(path.read_text())  # as a sweep file: 1e6 is a number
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


def _report(linear, simulation, reference, errors, tolerance, passed, out: Path | None) -> dict:
    """A check's report (the same keys for every check), written as JSON to ``out``."""
    report = {
        "linear": linear,
        "simulation": simulation,
        "reference": reference,
        "relative_error": errors,
        "tolerance": tolerance,
        "passed": bool(passed),
    }
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        write_atomic_bytes(out, (json.dumps(report, indent=2) + "\n").encode(), clean_stale=True)
    return report


def herrmann_jong(config_path: Path, out: Path | None = None, progress: bool = False) -> dict:
    """Run the check; returns the report (and writes it as JSON to ``out``)."""
    undamped_cfg, damped_cfg, tolerance = load_verify_config(config_path)
    model = undamped_cfg.model.resolve()
    mu_sequence = [0.1 * 2.0**-k for k in range(6)]
    linear = {
        "undamped": float(flutter_load(model, mu=0.0)[0]),
        "damped_limit": float(vanishing_damping_load(model)[0]),
        "mu_sequence": mu_sequence,
        "lam_cr_sequence": [float(v) for v in flutter_load(model, mu=np.array(mu_sequence))],
    }
    linear["ratio"] = linear["damped_limit"] / linear["undamped"]
    undamped = run_sweep(undamped_cfg, progress=progress)
    damped = run_sweep(damped_cfg, progress=progress)
    mu_small = float(damped_cfg.fixed["mu"])
    simulation = {
        "undamped": undamped_onset(undamped.frame),
        "damped": damped_crossing(damped.frame),
        "damped_mu": mu_small,
        "damped_linear": float(flutter_load(damped_cfg.model.resolve(), mu=mu_small)[0]),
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
    return _report(linear, simulation, REFERENCE, errors, tolerance, passed, out)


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


# --------------------------------------------------------------------------- Beck

#: The Beck check's settings (data, not literals in the code). The simulated sweep is
#: a fixed lam grid around the onset of the chain of ``simulated_n`` links (like the
#: Herrmann-Jong file's): small initial angles keep the first growing runs linear.
BECK_CHECK: dict = {
    "simulated_n": 5,
    "grid": {"start": 0.596, "stop": 0.620, "num": 25},  # lam (p = 25 lam: 14.9 .. 15.5)
    "initial_angle": 1.0e-14,  # rad, every link
    "t_end": 1000.0,  # s
    "dt": 0.05,  # s
    "engine": "auto",
}
#: References: Beck (1952) for the undamped column; for vanishing Kelvin-Voigt
#: (internal) damping the limit quoted in the literature on Ziegler's paradox
#: (Bolotin and Zhinzher), 10.94 EI/L^2.
BECK_REFERENCE: dict[str, float] = {"undamped": BECK_LOAD, "vanishing_damping": 10.94}
#: Relative errors allowed: the limits against the references (issue 12: 0.5 %), and
#: the simulated onset against the eigenvalue load of the same chain.
BECK_TOLERANCE: dict[str, float] = {"undamped": 5e-3, "vanishing_damping": 5e-3, "simulation": 5e-3}


def beck_simulated_onset(settings: dict | None = None) -> dict:
    """The undamped flutter onset of the chain of settings['simulated_n'] links from a
    simulated lam sweep (mu = eta = 0; ``undamped_onset`` on the measured growth
    rates), with the eigenvalue load of the same chain for comparison."""
    from pipeline.classification.classify import Thresholds
    from pipeline.models import get_model
    from pipeline.study.config import SolverConfig
    from pipeline.study.simulate import run_batch

    settings = {**BECK_CHECK, **(settings or {})}
    n = int(settings["simulated_n"])
    model = get_model("chain", "exact", n)
    grid = settings["grid"]
    lam = np.linspace(float(grid["start"]), float(grid["stop"]), int(grid["num"]))
    params = model.batch(lam=lam, mu=0.0, eta=0.0)
    y0 = model.initial_state(lam.size, **{f"q{i}_0": float(settings["initial_angle"]) for i in range(1, n + 1)})
    t_end = float(settings["t_end"])
    solver = SolverConfig(engine=settings["engine"], t_end=t_end, t_max=t_end, dt=float(settings["dt"]))
    out = run_batch(model, params, y0, solver, Thresholds())
    frame = pd.DataFrame({"lam": lam, **{k: out[k] for k in ("growth_rate", "settled_duration",
                                                              "settled_amplitude", "escape_time")}})  # fmt: skip
    onset = undamped_onset(frame)
    linear = float(flutter_load(model, mu=0.0, eta=0.0)[0])
    return {
        "n_links": n,
        "lam": onset,
        "p": n * n * onset,
        "lam_linear": linear,
        "p_linear": n * n * linear,
        "relative_error": _relative(onset, linear),
        "grid": [float(lam[0]), float(lam[-1]), int(lam.size)],
    }


def beck(out: Path | None = None, simulate: bool = True, settings: dict | None = None) -> dict:
    """Run the Beck check; returns the report (and writes it as JSON to ``out``).
    ``simulate=False`` skips the simulated sweep (eigenvalue parts only)."""
    study = beck_study()
    limits = study["limits"]
    errors = {
        "undamped": _relative(limits["undamped"]["limit"], BECK_REFERENCE["undamped"]),
        "vanishing_damping": _relative(limits["vanishing_damping"]["limit"], BECK_REFERENCE["vanishing_damping"]),
    }
    simulation = beck_simulated_onset(settings) if simulate else None
    if simulation is not None:
        errors["simulation"] = simulation["relative_error"]
    passed = all(value <= BECK_TOLERANCE[key] for key, value in errors.items())
    return _report(study, simulation, BECK_REFERENCE, errors, BECK_TOLERANCE, passed, out)


def beck_report_lines(report: dict) -> list[str]:
    """The Beck report as text lines for the terminal."""
    lin = report["linear"]
    und, van = lin["undamped"], lin["vanishing_damping"]
    lines = [
        "Beck's column as the limit of the follower chain: p_N = N^2 lam_N (EI/L^2)",
        f"{'N':>4}{'p_N undamped':>16}{'p_0(N) mu->0':>16}{'ratio':>10}{'time (s)':>10}",
    ]

    def num(value: float | None, width: int, digits: int) -> str:
        return f"{'-':>{width}}" if value is None else f"{value:{width}.{digits}f}"

    for i, n in enumerate(und["n_links"]):
        seconds = und["seconds"][i] + van["seconds"][i]
        lines.append(f"{n:4d}{num(und['p'][i], 16, 6)}{num(van['p'][i], 16, 6)}{num(lin['ratio_by_n'][i], 10, 5)}"
                     f"{seconds:10.2f}")  # fmt: skip
    lim = lin["limits"]
    ref, err, tol = report["reference"], report["relative_error"], report["tolerance"]
    lines += [
        f"limit N -> inf (Richardson in 1/N over N = {lim['undamped']['n_links']}):",
        f"  undamped          {lim['undamped']['limit']:.5f} +- {lim['undamped']['error']:.1e}"
        f"   Beck {ref['undamped']}: rel. error {err['undamped']:.1e}",
        f"  vanishing damping {lim['vanishing_damping']['limit']:.5f} +- {lim['vanishing_damping']['error']:.1e}"
        f"   literature {ref['vanishing_damping']}: rel. error {err['vanishing_damping']:.1e}",
        f"  ratio             {lim['ratio']:.5f} +- {lim['ratio_error']:.1e}",
    ]
    orders = lin["observed_orders"]["undamped"]
    if orders:
        shown = ", ".join(f"{o['n_links']}: {o['order']:.2f}" for o in orders)
        lines.append(f"observed order of p_N in 1/N (doubling N): {shown}")
    sim = report["simulation"]
    if sim is None:
        lines.append("simulation: skipped")
    else:
        lines.append(f"simulated onset, N = {sim['n_links']}: p = {sim['p']:.5f} (eigenvalues {sim['p_linear']:.5f}),"
                     f" rel. error {sim['relative_error']:.1e}")  # fmt: skip
    shown = ", ".join(f"{k} {v:g}" for k, v in tol.items())
    lines.append(f"tolerances: {shown} -> {'PASSED' if report['passed'] else 'FAILED'}")
    return lines


# --------------------------------------------------------------------------- Pflüger

#: The Pflüger check's tip-mass ratios alpha = M / (rho A L): Beck's column, both sides
#: of the dip and a heavy tip; the chain's N of the extrapolation (those of ``verify beck``).
PFLUGER_CHECK: dict = {"tip_mass": (0.0, 0.3, 0.6, 1.0, 10.0), "n_links": (5, 10, 20, 40)}
#: Relative error allowed between the chain's N -> infinity limit and the continuum (issue 12: 0.5 %),
#: and between the continuum at alpha = 0 and Beck's published 20.05 (given to 4 digits).
PFLUGER_TOLERANCE: dict[str, float] = {"continuum": 5e-3, "beck": 5e-4}


def pfluger(out: Path | None = None, tip_mass=None) -> dict:
    """The Pflüger check: the chain's Richardson-extrapolated undamped flutter load
    p(alpha) (``pipeline.analysis.pfluger.pfluger_curve``) against the continuous
    column's, solved directly from its boundary-value determinant
    (``pipeline.analysis.pfluger_continuum``, no chain code), for every alpha of
    ``tip_mass`` (default PFLUGER_CHECK); and the continuum at alpha = 0 against
    Beck's 20.05. Returns the report (written as JSON to ``out``)."""
    from pipeline.analysis import pfluger as chain_pfluger
    from pipeline.analysis import pfluger_continuum

    alphas = tuple(float(a) for a in (PFLUGER_CHECK["tip_mass"] if tip_mass is None else tip_mass))
    curve = chain_pfluger.pfluger_curve(alphas, PFLUGER_CHECK["n_links"])
    continuum = [pfluger_continuum.flutter_load(a).to_dict() for a in alphas]
    errors = {
        "continuum": [_relative(lim, ref["p"]) for lim, ref in zip(curve.limit, continuum, strict=True)],
    }
    reference = {"continuum": [ref["p"] for ref in continuum], "beck": pfluger_continuum.BECK_LOAD}
    if 0.0 in alphas:
        errors["beck"] = _relative(continuum[alphas.index(0.0)]["p"], pfluger_continuum.BECK_LOAD)
    passed = (
        max(errors["continuum"]) <= PFLUGER_TOLERANCE["continuum"]
        and errors.get("beck", 0.0) <= (PFLUGER_TOLERANCE["beck"])
    )
    return _report(curve.to_dict(), continuum, reference, errors, PFLUGER_TOLERANCE, passed, out)


def pfluger_report_lines(report: dict) -> list[str]:
    """The Pflüger report as text lines for the terminal."""
    lin, sim, err = report["linear"], report["simulation"], report["relative_error"]
    lines = [
        "Pflüger column: undamped flutter load p (EI/L^2) against the tip-mass ratio alpha = M / (rho A L)",
        f"{'alpha':>8}"
        + "".join(f"{'N = ' + str(n):>12}" for n in lin["n_links"])
        + f"{'N -> inf':>12}{'+-':>9}{'continuum':>12}{'rel. error':>12}",
    ]
    for j, alpha in enumerate(lin["tip_mass"]):
        row = "".join(f"{lin['p'][i][j]:12.5f}" for i in range(len(lin["n_links"])))
        lines.append(f"{alpha:8g}{row}{lin['limit'][j]:12.5f}{lin['error'][j]:9.1e}{sim[j]['p']:12.5f}"
                     f"{err['continuum'][j]:12.1e}")  # fmt: skip
    lines.append("continuum: the clamped Euler-Bernoulli column's 4x4 boundary-value determinant (two lowest")
    lines.append("  Omega^2 merging), solved with scipy; the chain: Richardson in 1/N over N = "
                 f"{lin['n_links']}")  # fmt: skip
    if "beck" in err:
        lines.append(f"continuum at alpha = 0: {sim[lin['tip_mass'].index(0.0)]['p']:.5f}, Beck (1952) "
                     f"{report['reference']['beck']}: rel. error {err['beck']:.1e}")  # fmt: skip
    tol = report["tolerance"]
    lines.append(f"tolerances: continuum {tol['continuum']:g}, beck {tol['beck']:g} -> "
                 f"{'PASSED' if report['passed'] else 'FAILED'}")  # fmt: skip
    return lines
