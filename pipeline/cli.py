"""``python -m pipeline``: thin argparse front door; every subcommand calls library
functions that tests call too. ``main(argv) -> int`` never lets a traceback reach a
user for bad input: it prints one line and returns 2."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from pipeline.study.config import ConfigError

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class UsageError(Exception):
    """Bad command-line input: reported in one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line instead of usage + message
        raise UsageError(f"{self.prog}: error: {message}")


def _json_value(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _print_json(data: dict) -> None:
    print(json.dumps({key: _json_value(value) for key, value in data.items()}, indent=2))


# --------------------------------------------------------------------------- simulate
def _add_model_flags(parser: argparse.ArgumentParser) -> None:
    from pipeline.models.legacy import PAPER_PARAMETERS

    for name in ("lam", "mu", "c", "kappa", "beta", "gamma"):
        parser.add_argument(
            f"--{name}",
            type=float,
            default=PAPER_PARAMETERS[name],
            help=f"{name} (default {PAPER_PARAMETERS[name]})",
        )
    parser.add_argument("--model", choices=("cubic", "exact"), default="cubic")


def cmd_simulate(args: argparse.Namespace) -> int:
    from pipeline.study.single import simulate_point

    summary, written = simulate_point(
        {name: getattr(args, name) for name in ("lam", "mu", "c", "kappa", "beta", "gamma")},
        {"q1_0": args.q0[0], "q2_0": args.q0[1], "v1_0": args.v0[0], "v2_0": args.v0[1]},
        solver={
            "model": args.model,
            "t_end": args.t_end,
            "t_max": args.t_max,
            "dt": args.dt,
            "escape_radius": args.escape_radius,
            "engine": "numpy",
        },
        out_dir=Path(args.out),
    )
    if args.json:
        _print_json(summary)
    else:
        print(
            f"{summary['model']} model, lam = {summary['lam']:g}, mu = {summary['mu']:g}, c = {summary['c']:g}: "
            f"{summary['label']}"
        )
        for key in (
            "amplitude_q1",
            "amplitude_q2",
            "growth_rate",
            "period",
            "escape_time",
            "decay_time",
            "linear_abscissa",
            "t_end_used",
            "dt",
        ):
            print(f"  {key:16} {summary[key]}")
        for path in written:
            print(f"  wrote {path}")
    return EXIT_OK


# --------------------------------------------------------------------------- boundary
def cmd_boundary(args: argparse.Namespace) -> int:
    import numpy as np

    from pipeline.analysis.linear import flutter_load, vanishing_damping_load

    try:
        arrays = np.broadcast_arrays(
            *(np.asarray(getattr(args, k), float) for k in ("mu", "c", "kappa", "beta", "gamma"))
        )
    except ValueError as err:
        raise UsageError("pipeline boundary: error: list arguments must have equal lengths or length 1") from err
    mu, c, kappa, beta, gamma = arrays
    for name, values, low, strict in (
        ("mu", mu, 0.0, False),
        ("c", c, 0.0, True),
        ("kappa", kappa, 0.0, True),
        ("beta", beta, 0.0, False),
    ):
        bad = ~np.isfinite(values) | ((values <= low) if strict else (values < low))
        if bad.any():
            rule = f"> {low:g}" if strict else f">= {low:g}"
            raise UsageError(f"pipeline boundary: error: --{name} {values[bad][0]:g}; allowed: finite values {rule}")
    if args.limit:
        result = {"beta": beta.tolist(), "lam_0": vanishing_damping_load(c, kappa, beta, gamma).tolist()}
        axis, key = "beta", "lam_0"
    else:
        result = {"mu": mu.tolist(), "lam_cr": flutter_load(mu, c, kappa, beta, gamma).tolist()}
        axis, key = "mu", "lam_cr"
    if args.json:
        print(json.dumps({k: [_json_value(v) for v in vs] for k, vs in result.items()}))
    else:
        print(f"{axis:>10} {key:>12}")
        for a, b in zip(result[axis], result[key], strict=True):
            print(f"{a:10.6g} {b:12.9f}")
    return EXIT_OK


# --------------------------------------------------------------------------- sweep
SWEEP_OVERRIDES = {
    "out": "output",
    "n_jobs": "run.n_jobs",
    "chunk_size": "run.chunk_size",
    "backend": "run.backend",
    "scheduler": "run.scheduler",
    "t_end": "solver.t_end",
    "t_max": "solver.t_max",
    "dt": "solver.dt",
    "engine": "solver.engine",
    "model": "solver.model",
}


def cmd_sweep(args: argparse.Namespace) -> int:
    from pipeline.study.config import load_config
    from pipeline.study.sweep import run_sweep

    overrides = {key: getattr(args, flag) for flag, key in SWEEP_OVERRIDES.items()}
    config = load_config(args.config, overrides)
    outcome = run_sweep(config, force=args.force, progress=False if args.quiet else None)
    counts = ", ".join(f"{label} {count}" for label, count in outcome.label_counts().items() if count)
    print(
        f"wrote {outcome.path}: {len(outcome.frame)} runs in {outcome.seconds:.1f} s "
        f"({outcome.runs_per_second:.1f} runs/s; {outcome.computed_chunks} chunks computed, "
        f"{outcome.cached_chunks} cached)"
    )
    print(f"labels: {counts}")
    if args.metrics:
        from pipeline.study.store import write_atomic_bytes

        path = Path(args.metrics)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic_bytes(path, (json.dumps(outcome.metrics(), indent=2) + "\n").encode())
    return EXIT_OK


# --------------------------------------------------------------------------- plot
def cmd_plot(args: argparse.Namespace) -> int:
    from pipeline.report.charts import write_charts

    results = Path(args.results)
    if not results.exists():
        raise UsageError(f"pipeline plot: error: {results}: no such results file")
    folder = Path(args.figures_dir) if args.figures_dir else None
    for path in write_charts(results, out=Path(args.out) if args.out else None, fmt=args.format, folder=folder):
        print(f"wrote {path}")
    return EXIT_OK


# --------------------------------------------------------------------------- verify
def cmd_verify(args: argparse.Namespace) -> int:
    from pipeline.study.verify import herrmann_jong, report_lines

    report = herrmann_jong(Path(args.config), out=Path(args.out))
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print("\n".join(report_lines(report)))
    return EXIT_OK if report["passed"] else EXIT_FAILED


# --------------------------------------------------------------------------- hopf
def cmd_hopf(args: argparse.Namespace) -> int:
    from pipeline.analysis.hopf import hopf_point

    try:
        point = hopf_point(args.mu, c=args.c, kappa=args.kappa, beta=args.beta, gamma=args.gamma, model=args.model)
    except ValueError as err:
        raise UsageError(f"pipeline hopf: error: {err}") from err
    data = point.to_dict()
    if args.json:
        _print_json(data)
    else:
        for key, value in data.items():
            print(f"{key:20} {value}")
    return EXIT_OK


# --------------------------------------------------------------------------- bench
def cmd_bench(args: argparse.Namespace) -> int:
    from pipeline.bench import format_report, run_benchmarks

    report = run_benchmarks(quick=args.quick)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    if args.out:
        from pipeline.study.store import write_atomic_bytes

        write_atomic_bytes(Path(args.out), (json.dumps(report, indent=2) + "\n").encode())
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="pipeline", description="Stability maps of follower-force columns.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("simulate", help="one parameter point: summary, figure and trajectory")
    _add_model_flags(p)
    p.add_argument("--q0", nargs=2, type=float, default=(0.01, 0.01), metavar=("Q1", "Q2"), help="rad")
    p.add_argument("--v0", nargs=2, type=float, default=(0.0, 0.0), metavar=("V1", "V2"), help="rad/s")
    p.add_argument("--t-end", type=float, default=400.0, help="s (default 400)")
    p.add_argument("--t-max", type=float, default=None, help="s (default 4 x t-end)")
    p.add_argument("--dt", default="auto", help="s, or auto (default)")
    p.add_argument("--escape-radius", type=float, default=2.5, help="rad (default 2.5)")
    p.add_argument("--out", default="results/simulate", help="output folder (default results/simulate)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(handler=cmd_simulate)

    p = sub.add_parser("boundary", help="linear flutter load lam_cr(mu), or lam_0(beta) with --limit")
    p.add_argument("--mu", nargs="+", type=float, default=[0.0])
    for name, default in (("c", 1.0), ("kappa", 1.0), ("beta", 1.0), ("gamma", 0.0)):
        p.add_argument(f"--{name}", nargs="+", type=float, default=[default])
    p.add_argument("--limit", action="store_true", help="vanishing-damping limit lam_0 = lim lam_cr as mu -> 0")
    p.add_argument("--json", action="store_true")
    p.set_defaults(handler=cmd_boundary)

    p = sub.add_parser("sweep", help="run a YAML sweep into a Parquet table")
    p.add_argument("config", help="sweep file, e.g. configs/lambda_mu.yaml")
    p.add_argument("--out", default=None, help="output Parquet path")
    p.add_argument("--n-jobs", type=int, default=None)
    p.add_argument("--chunk-size", type=int, default=None)
    p.add_argument("--backend", default=None, help="loky | threads | sequential | dask")
    p.add_argument("--scheduler", default=None, help="dask scheduler address (with --backend dask)")
    p.add_argument("--engine", default=None, help="auto | numpy | numba")
    p.add_argument("--model", default=None, help="cubic | exact")
    p.add_argument("--t-end", type=float, default=None)
    p.add_argument("--t-max", type=float, default=None)
    p.add_argument("--dt", default=None, help="s, or auto")
    p.add_argument("--force", action="store_true", help="recompute cached chunks")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--metrics", default=None, help="also write label counts as JSON here (for DVC)")
    p.set_defaults(handler=cmd_sweep)

    p = sub.add_parser("plot", help="stability charts of a results file")
    p.add_argument("results", help="results Parquet file")
    p.add_argument("--out", default=None, help="path of the stability map (others beside it)")
    p.add_argument("--format", choices=("png", "svg", "pdf"), default=None)
    p.add_argument("--figures-dir", default=None, help="folder for the charts (default: figures/ beside the file)")
    p.set_defaults(handler=cmd_plot)

    p = sub.add_parser("verify", help="reproduce a classical result")
    p.add_argument("check", choices=("herrmann-jong",))
    p.add_argument("--config", default="configs/herrmann_jong.yaml")
    p.add_argument("--out", default="results/herrmann_jong.json")
    p.add_argument("--json", action="store_true")
    p.set_defaults(handler=cmd_verify)

    p = sub.add_parser("hopf", help="Hopf bifurcation at the flutter boundary")
    _add_model_flags(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(handler=cmd_hopf)

    p = sub.add_parser("bench", help="throughput benchmarks")
    p.add_argument("--quick", action="store_true", help="a small workload (for tests)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", default=None, help="also write the JSON report there (e.g. benchmarks/<date>.json)")
    p.set_defaults(handler=cmd_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line ``argv`` (default sys.argv[1:]); returns the exit status."""
    try:
        args = build_parser().parse_args(argv)
        return args.handler(args)
    except (UsageError, ConfigError) as err:
        message = str(err)
        print(message if message.startswith("pipeline") else f"pipeline: error: {message}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("pipeline: interrupted; finished chunks are kept and a rerun resumes", file=sys.stderr)
        return 130
