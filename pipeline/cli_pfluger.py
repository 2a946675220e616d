"""``python -m pipeline pfluger [curve|lyapunov|umbrella|figures] ...``: the Pflüger column,
the type of its Hopf point and the damping distribution of the follower chain, from the
eigenvalues (``pipeline.analysis.pfluger``), in Beck's units p = F L^2 / EI = N^2 lam.

    pipeline pfluger --alpha 0 0.1 0.3 0.6 1 10 --n-links 5 10 20 40 [--continuum] [--json]
    pipeline pfluger lyapunov --n-links 5 --alpha 10 --tip-inertia 0 --ratio 1 31.6 1000 --mu-beck 0.01
    pipeline pfluger umbrella --angle 0 45 90 --n-links 5 10 20 40
    pipeline pfluger figures --config configs/pfluger.yaml --figures-dir docs
                                                 (docs/pfluger.png, docs/umbrella.png)

``curve`` (the default) prints p per alpha and N and the Richardson limit N -> infinity
with its error estimate; ``--continuum`` adds the continuous column's load solved from
its own boundary-value determinant (``pipeline.analysis.pfluger_continuum``). The
``verify pfluger`` check is ``verify_command`` (``pipeline.cli.cmd_verify`` dispatches to
it). Bad input is one line on stderr and exit status 2 (``pipeline.cli.main`` reports
the UsageError raised here; ``main`` below does the same for ``python -m
pipeline.cli_pfluger``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

#: Allowed numbers of links: N = 1 has no flutter load; the chain goes to 40.
N_LINKS_RANGE = (2, 40)
#: Largest tip-mass ratio / tip inertia accepted (the chain's parameter range).
TIP_LIMIT = 1e6
#: What ``pfluger`` computes.
STUDIES = ("curve", "lyapunov", "umbrella", "figures")
#: Default JSON report of ``verify pfluger``.
VERIFY_OUT = "results/pfluger.json"


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``pfluger`` subcommand to ``subparsers`` (of ``pipeline.cli.build_parser``)."""
    from pipeline.analysis.pfluger import LYAPUNOV_GRID, PFLUGER_N, TIP_MASS_RATIOS, UMBRELLA_ANGLES, UMBRELLA_N

    p = subparsers.add_parser(
        "pfluger", help="the Pflüger column (flutter load against tip mass), l1 of its Hopf point, damping direction"
    )
    p.add_argument("study", nargs="?", choices=STUDIES, default="curve",
                   help="curve (default): p(alpha) per N and N -> inf; lyapunov: l1 at the damped flutter point; "
                        "umbrella: vanishing-damping load per damping direction; figures: draw the charts")  # fmt: skip
    p.add_argument("--alpha", type=float, nargs="+", default=None, metavar="A",
                   help=f"tip-mass ratios M / (rho A L) (curve default: {len(TIP_MASS_RATIOS)} from 0 to 1000; "
                        f"lyapunov default {' '.join(f'{a:g}' for a in LYAPUNOV_GRID['tip_mass'])}; "
                        "umbrella 0)")  # fmt: skip
    p.add_argument("--n-links", type=int, nargs="+", default=None, metavar="N",
                   help=f"chains of N links, {N_LINKS_RANGE[0]}..{N_LINKS_RANGE[1]} (default "
                        f"{' '.join(map(str, PFLUGER_N))}; lyapunov {' '.join(map(str, LYAPUNOV_GRID['n_links']))}"
                        f"; umbrella {' '.join(map(str, UMBRELLA_N))})")  # fmt: skip
    p.add_argument("--continuum", action="store_true",
                   help="curve: also the continuous column's load (own determinant) and the difference")  # fmt: skip
    p.add_argument("--tip-inertia", type=float, nargs="+", default=None, metavar="I",
                   help="tip rotary inertia J / (rho A L^3) (lyapunov default "
                        f"{' '.join(f'{v:g}' for v in LYAPUNOV_GRID['tip_inertia'])}; umbrella 0)")  # fmt: skip
    p.add_argument("--ratio", type=float, nargs="+", default=None, metavar="R",
                   help="lyapunov: external / internal damping eta_B / mu_B in Beck's units (default "
                        f"{' '.join(f'{v:g}' for v in LYAPUNOV_GRID['ratio'])})")  # fmt: skip
    p.add_argument(
        "--mu-beck",
        type=float,
        default=None,
        metavar="MU_B",
        help=f"lyapunov: internal damping mu_B in Beck's units (default {LYAPUNOV_GRID['mu_beck']:g})",
    )
    p.add_argument("--angle", type=float, nargs="+", default=None, metavar="DEG",
                   help="umbrella: damping directions phi in degrees, 0 (joint only) .. 90 (external only); "
                        f"default {len(UMBRELLA_ANGLES)} from 0 to 90")  # fmt: skip
    p.add_argument(
        "--figures-dir",
        default=None,
        metavar="DIR",
        help="figures: folder for pfluger.png and umbrella.png (required for figures)",
    )
    p.add_argument(
        "--config",
        default=None,
        metavar="FILE",
        help="figures: the grids to compute, e.g. configs/pfluger.yaml (default: the package's)",
    )
    p.add_argument("--out", default=None, metavar="PATH", help="also write the JSON report there")
    p.add_argument("--force", action="store_true",
                   help="figures: replace files of the figures' names that are not earlier figures")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the JSON report instead of the table")
    p.set_defaults(handler=run)
    return p


def _usage(message: str) -> Exception:
    from pipeline.cli import UsageError

    return UsageError(f"pipeline pfluger: error: command line: {message}")


def _values(flag: str, values: Sequence[float] | None, low: float, high: float, words: str) -> None:
    for value in values or ():
        if not (math.isfinite(value) and low <= value <= high):
            raise _usage(f"{flag} {value:g}; allowed: {words}")


def check(args: argparse.Namespace) -> None:
    """Refuse (UsageError, one line) options that are out of range or unused by the study."""
    low, high = N_LINKS_RANGE
    for n in args.n_links or ():
        if not low <= n <= high:
            raise _usage(f"--n-links {n}; allowed: integers {low}..{high} (N = 1 has no flutter load)")
    if args.n_links and len(set(args.n_links)) != len(args.n_links):
        raise _usage(f"--n-links {' '.join(map(str, args.n_links))}; allowed: different numbers of links")
    if args.study == "umbrella" and args.n_links is not None and len(args.n_links) < 2:
        raise _usage("umbrella: --n-links needs two N or more (the limit N -> infinity is extrapolated)")
    _values("--alpha", args.alpha, 0.0, TIP_LIMIT, f"finite numbers from 0 to {TIP_LIMIT:g}")
    _values("--tip-inertia", args.tip_inertia, 0.0, TIP_LIMIT, f"finite numbers from 0 to {TIP_LIMIT:g}")
    _values("--ratio", args.ratio, 0.0, 1e12, "finite numbers from 0 to 1e12")
    _values("--angle", args.angle, 0.0, 90.0, "degrees from 0 to 90")
    if args.mu_beck is not None:
        _values("--mu-beck", [args.mu_beck], 1e-12, 1e3, "a number from 1e-12 to 1000")
    used = {
        "curve": {"alpha", "n_links", "continuum"},
        "lyapunov": {"alpha", "n_links", "tip_inertia", "ratio", "mu_beck"},
        "umbrella": {"alpha", "n_links", "tip_inertia", "angle"},
        "figures": {"figures_dir", "config", "force"},
    }[args.study]
    for name in ("alpha", "n_links", "continuum", "tip_inertia", "ratio", "mu_beck", "angle", "figures_dir", "config",
                 "force"):  # fmt: skip
        if name not in used and getattr(args, name) not in (None, False):
            others = [s for s, names in (("curve", {"alpha", "n_links", "continuum"}),
                                         ("lyapunov", {"tip_inertia", "ratio", "mu_beck", "alpha", "n_links"}),
                                         ("umbrella", {"angle", "tip_inertia", "alpha", "n_links"}),
                                         ("figures", {"figures_dir", "config", "force"})) if name in names]  # fmt: skip
            raise _usage(f"--{name.replace('_', '-')}: not used by `pfluger {args.study}`; allowed with: "
                         f"{', '.join(others)}")  # fmt: skip
    if (
        args.study == "umbrella"
        and len(args.alpha or [0.0]) > 1
        or args.study == "umbrella"
        and (len(args.tip_inertia or [0.0]) > 1)
    ):
        raise _usage("umbrella: --alpha and --tip-inertia take one value each")
    if args.study == "figures" and args.figures_dir is None:
        raise _usage("figures: --figures-dir DIR is required (e.g. docs)")


def curve_report(alpha: Sequence[float] | None, n_links: Sequence[int] | None, continuum: bool) -> dict:
    """The Pflüger curve (``PflugerCurve.to_dict``), with ``continuum``: the continuous
    column's loads and the relative difference of the N -> infinity limit from them."""
    from pipeline.analysis import pfluger

    kwargs = {}
    if alpha is not None:
        kwargs["tip_mass"] = list(alpha)
    if n_links is not None:
        kwargs["n_links"] = list(n_links)
    curve = pfluger.pfluger_curve(**kwargs)
    report = curve.to_dict()
    report["limit"] = [_plain(v) for v in report["limit"]]
    report["error"] = [_plain(v) for v in report["error"]]
    report["p"] = [[_plain(v) for v in row] for row in report["p"]]
    a_min, p_min = curve.minimum() if any(math.isfinite(v) for v in curve.limit) else (None, None)
    report["minimum"] = {"tip_mass": a_min, "limit": p_min}
    if continuum:
        from pipeline.analysis import pfluger_continuum

        refs = [pfluger_continuum.flutter_load(a).to_dict() for a in report["tip_mass"]]
        report["continuum"] = refs
        a_dip, p_dip = pfluger_continuum.minimum()
        report["continuum_minimum"] = {"tip_mass": a_dip, "p": p_dip, "bracket": list(pfluger_continuum.DIP_BRACKET)}
        report["continuum_relative_error"] = [
            None if lim is None else abs(lim - ref["p"]) / ref["p"] for lim, ref in zip(report["limit"], refs,
                                                                                        strict=True)
        ]  # fmt: skip
    return report


def _plain(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def curve_lines(report: dict) -> list[str]:
    """The curve report as a table for the terminal."""
    ns = report["n_links"]
    head = f"{'alpha':>9}" + "".join(f"{'N = ' + str(n):>11}" for n in ns) + f"{'N -> inf':>11}{'+-':>9}"
    if "continuum" in report:
        head += f"{'continuum':>11}{'rel. diff':>11}"
    lines = ["Pflüger column: undamped flutter load p = F L^2 / EI against alpha = M / (rho A L)", head]

    def num(v: float | None, width: int = 11, fmt: str = ".5f") -> str:
        return f"{'-':>{width}}" if v is None else f"{v:{width}{fmt}}"

    for j, alpha in enumerate(report["tip_mass"]):
        line = f"{alpha:9g}" + "".join(num(report["p"][i][j]) for i in range(len(ns)))
        line += num(report["limit"][j]) + num(report["error"][j], 9, ".1e")
        if "continuum" in report:
            line += num(report["continuum"][j]["p"]) + num(report["continuum_relative_error"][j], 11, ".1e")
        lines.append(line)
    if len(ns) >= 2:
        lines.append(f"N -> inf: Richardson (Neville) in 1/N over N = {ns}; +-: the change of its last step")
    m = report["minimum"]
    if m["limit"] is not None and len(report["tip_mass"]) > 1:
        lines.append(f"smallest extrapolated load on this grid: {m['limit']:.5f} at alpha = {m['tip_mass']:g}")
    if "continuum" in report:
        dip = report["continuum_minimum"]
        lines.append(f"continuum minimum (alpha in {dip['bracket']}): p = {dip['p']:.5f} at alpha = "
                     f"{dip['tip_mass']:.4f}")  # fmt: skip
        lines.append("continuum: clamped Euler-Bernoulli column, tip mass, follower force; its 4x4 boundary-value "
                     "determinant solved directly (pipeline.analysis.pfluger_continuum)")  # fmt: skip
    return lines


def lyapunov_report(args: argparse.Namespace) -> dict:
    """``pfluger.lyapunov_scan`` over the given grid (defaults: LYAPUNOV_GRID)."""
    from pipeline.analysis import pfluger

    grid = pfluger.LYAPUNOV_GRID
    rows = pfluger.lyapunov_scan(
        args.n_links or grid["n_links"], args.alpha or grid["tip_mass"], args.tip_inertia or grid["tip_inertia"],
        args.ratio or grid["ratio"], grid["mu_beck"] if args.mu_beck is None else args.mu_beck,
    )  # fmt: skip
    changes = pfluger.sign_changes(rows)
    return {
        "mu_beck": grid["mu_beck"] if args.mu_beck is None else args.mu_beck,
        "rows": [row.to_dict() for row in rows],
        "sign_changes": [[a.to_dict(), b.to_dict()] for a, b in changes],
    }


def lyapunov_lines(report: dict) -> list[str]:
    lines = [
        f"First Lyapunov coefficient at the damped flutter point (mu_B = {report['mu_beck']:g}, eta_B = ratio mu_B)",
        f"{'N':>4}{'alpha':>9}{'iota':>9}{'ratio':>10}{'p':>11}{'l1':>12}  type",
    ]
    for r in report["rows"]:
        p = "-" if r["p"] is None else f"{r['p']:.5f}"
        l1 = "-" if r["l1"] is None else f"{r['l1']:.4g}"
        lines.append(f"{r['n_links']:4d}{r['tip_mass']:9g}{r['tip_inertia']:9g}{r['ratio']:10g}{p:>11}{l1:>12}  "
                     f"{r['type']}")  # fmt: skip
    lines.append(f"sign changes between grid neighbours: {len(report['sign_changes'])}")
    return lines


def umbrella_report(args: argparse.Namespace) -> dict:
    """``pfluger.umbrella`` over the given directions (defaults: UMBRELLA_ANGLES, UMBRELLA_N)."""
    from pipeline.analysis import pfluger

    fixed = {}
    if args.alpha:
        fixed["tip_mass"] = float(args.alpha[0])
    if args.tip_inertia:
        fixed["tip_inertia"] = float(args.tip_inertia[0])
    u = pfluger.umbrella(args.angle or pfluger.UMBRELLA_ANGLES, args.n_links or pfluger.UMBRELLA_N, **fixed)
    report = u.to_dict()
    for key in ("limit", "limit_error", "undamped"):
        report[key] = [_plain(v) for v in report[key]]
    report["p"] = [[_plain(v) for v in row] for row in report["p"]]
    report["error"] = [[_plain(v) for v in row] for row in report["error"]]
    report["undamped_limit"] = _plain(report["undamped_limit"])
    report["ratio_to_undamped"] = [[None if v is None or u is None else v / u for v in row]
                                   for row, u in zip(report["p"], report["undamped"], strict=True)]  # fmt: skip
    return report


def umbrella_lines(report: dict) -> list[str]:
    ns = report["n_links"]
    lines = [
        "Vanishing-damping load p_0 along (mu_B, eta_B) = eps (cos phi, sin phi), eps -> 0 (Beck's units)",
        f"{'phi':>7}{'eta_B/mu_B':>12}" + "".join(f"{'N = ' + str(n):>11}" for n in ns) + f"{'N -> inf':>11}{'+-':>9}",
    ]
    for j, angle in enumerate(report["angles"]):
        ratio = report["ratio"][j]
        shown = "inf" if ratio is None else f"{ratio:.4g}"
        row = "".join(f"{report['p'][i][j]:11.5f}" if report["p"][i][j] is not None else f"{'-':>11}"
                      for i in range(len(ns)))  # fmt: skip
        lim, err = report["limit"][j], report["limit_error"][j]
        lines.append(f"{angle:7g}{shown:>12}{row}{lim:11.5f}{err:9.1e}")
    for j, angle in enumerate(report["angles"]):
        ratios = [report["ratio_to_undamped"][i][j] for i in range(len(ns))]
        shown = ", ".join("-" if r is None else f"{r:.3f}" for r in ratios)
        lines.append(f"p_0 / undamped at phi = {angle:g}: {shown} (N = {', '.join(map(str, ns))})")
    und = report["undamped_limit"]
    lines.append("undamped: " + ", ".join(f"N = {n}: {v:.5f}" for n, v in zip(ns, report["undamped"], strict=True))
                 + (f"; N -> inf {und:.5f}" if und is not None else ""))  # fmt: skip
    return lines


def run(args: argparse.Namespace) -> int:
    """Compute what ``args.study`` names; print a table or JSON; optionally write it."""
    from pipeline.cli import EXIT_OK
    from pipeline.study.store import OutputPathError, check_output

    check(args)
    if args.out is not None:
        try:  # before any work
            check_output(Path(args.out), "metrics")
        except OutputPathError as err:
            raise _usage(f"--out {err}") from None
    if args.study == "figures":
        from pipeline.report.pfluger_charts import FILES, write_figures
        from pipeline.study.figure_files import check_replaceable
        from pipeline.study.pfluger_config import defaults, load_settings
        from pipeline.study.store import check_folder

        settings = load_settings(args.config) if args.config is not None else defaults()  # ConfigError: exit 2
        folder = Path(args.figures_dir)
        try:  # before any work: only earlier figures are replaced without --force
            check_folder(folder)
            for name in FILES.values():
                check_replaceable(folder / name, "figure", force=args.force)
            folder.mkdir(parents=True, exist_ok=True)
        except OutputPathError as err:
            raise _usage(f"--figures-dir {err}") from None
        except OSError as err:
            raise _usage(f"--figures-dir {folder}: cannot make it ({err.strerror})") from None
        paths = write_figures(folder, settings)
        report = {"figures": [str(p) for p in paths], "settings": settings}
        lines = [f"wrote {p}" for p in paths]
    elif args.study == "curve":
        report = curve_report(args.alpha, args.n_links, args.continuum)
        lines = curve_lines(report)
    elif args.study == "lyapunov":
        report = lyapunov_report(args)
        lines = lyapunov_lines(report)
    else:
        report = umbrella_report(args)
        lines = umbrella_lines(report)
    text = json.dumps(report, indent=2)
    if args.out is not None:
        from pipeline.study.store import write_atomic_bytes

        write_atomic_bytes(Path(args.out), (text + "\n").encode())
    print(text if args.json else "\n".join(lines))
    return EXIT_OK


def verify_command(args: argparse.Namespace) -> int:
    """``pipeline verify pfluger [--out PATH] [--json]``: ``pipeline.study.verify.pfluger``;
    exit 0 when it passes, 1 when off (``pipeline.cli.cmd_verify`` calls this)."""
    from pipeline.cli import EXIT_FAILED, EXIT_OK, UsageError
    from pipeline.study.store import OutputPathError, check_output
    from pipeline.study.verify import pfluger, pfluger_report_lines

    unused = {"--config": getattr(args, "config", None), "--no-simulation": getattr(args, "no_simulation", False),
              "--figure": getattr(args, "figure", None)}  # fmt: skip
    for flag, value in unused.items():
        if value:
            raise UsageError(f"pipeline verify: error: command line: {flag}: not used by verify pfluger; "
                             "allowed: --out, --json")  # fmt: skip
    out = Path(getattr(args, "out", None) or VERIFY_OUT)
    try:  # before any work
        check_output(out, "metrics")
    except OutputPathError as err:
        raise UsageError(f"pipeline verify: error: command line: --out {err}") from None
    report = pfluger(out=out)
    print(json.dumps(report, indent=2) if getattr(args, "json", False) else "\n".join(pfluger_report_lines(report)))
    return EXIT_OK if report["passed"] else EXIT_FAILED


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m pipeline.cli_pfluger [pfluger options]`` (and ``... verify``): the same
    commands before ``pipeline.cli`` registers them; bad input one line, exit 2."""
    from pipeline.cli import EXIT_USAGE, UsageError, _Parser
    from pipeline.study.config import ConfigError

    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv[:1] == ["verify"]:
            parser = _Parser(prog="pipeline verify")
            parser.add_argument("check", choices=("pfluger",))
            parser.add_argument("--out", default=None)
            parser.add_argument("--json", action="store_true")
            return verify_command(parser.parse_args(argv[1:]))
        parser = _Parser(prog="pipeline")
        sub = parser.add_subparsers(dest="command", parser_class=_Parser)
        add_parser(sub)
        args = parser.parse_args(["pfluger", *argv])
        return args.handler(args)
    except (UsageError, ConfigError) as err:
        message = str(err)
        print(message if message.startswith("pipeline") else f"pipeline: error: {message}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
