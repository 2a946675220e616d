"""``python -m pipeline basins CONFIG [--samples K] [--seed S] [--out PATH]``: basin
stability fractions of a sweep file with a ``basins:`` section
(``pipeline.study.basins``). Finished batches are kept in a chunk cache beside the
output, so a run stopped by Ctrl-C resumes where it was (``--force`` recomputes). Bad
input is one line on stderr and exit status 2 (``pipeline.cli.main`` reports the
UsageError / ConfigError raised here)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``basins`` subcommand to ``subparsers`` (of ``pipeline.cli.build_parser``)."""
    p = subparsers.add_parser("basins", help="basin-stability fractions: K sampled initial states per grid cell")
    p.add_argument("config", help="sweep file with a basins: section, e.g. configs/basins_lambda.yaml")
    p.add_argument(
        "--samples", type=int, default=None, metavar="K", help="initial states per cell (default: the file's)"
    )
    p.add_argument("--seed", type=int, default=None, metavar="S", help="random seed >= 0 (default: the file's)")
    p.add_argument("--out", default=None, metavar="PATH", help="output Parquet path (default: the file's output)")
    p.add_argument("--figure", default=None, metavar="PATH", help="also draw the fractions chart into this file")
    p.add_argument("--outcome", default=None, help="2-D grids: the label whose fraction is mapped (default stable)")
    p.add_argument(
        "--force",
        action="store_true",
        help="recompute cached chunks; replace an existing --out that is not a table, a --figure that is not a figure",
    )
    p.set_defaults(handler=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run the basins study of ``args.config``; print where it went and its fractions."""
    from pipeline.cli import EXIT_OK, UsageError
    from pipeline.study.basins import basins_study, load_basins
    from pipeline.study.store import OutputPathError, check_output

    config, basins = load_basins(args.config)
    basins = basins.with_values("command line", samples=args.samples, seed=args.seed)
    basins.check(config)
    out = Path(args.out) if args.out is not None else config.output
    try:
        check_output(out, "results", force=args.force, inputs=(args.config,), study=config)
    except OutputPathError as err:
        raise UsageError(f"pipeline basins: error: {err}") from None
    from pipeline.classification.classify import LABELS

    if args.outcome is not None and args.outcome not in LABELS:
        raise UsageError(f"pipeline basins: error: --outcome {args.outcome!r}; allowed: {', '.join(LABELS)}")
    if args.figure is not None and Path(args.figure).suffix.lower() not in (".png", ".svg", ".pdf"):
        raise UsageError(f"pipeline basins: error: --figure {args.figure}: must end in .png, .svg or .pdf")
    if args.figure is not None:
        from pipeline.study.figure_files import check_replaceable

        try:  # before any work: its folder, and only an earlier figure is replaced without --force
            check_replaceable(args.figure, "figure", force=args.force)
        except OutputPathError as err:
            raise UsageError(f"pipeline basins: error: --figure {err}") from None
    try:  # its chunk cache folder is made (and refused) before any batch runs
        outcome = basins_study(config, basins, out, fresh=args.force)
    except OutputPathError as err:
        raise UsageError(f"pipeline basins: error: {err}") from None
    chunks = outcome.computed_chunks + outcome.cached_chunks
    print(
        f"wrote {outcome.path}: {config.n_points} cells x {basins.samples} samples = {outcome.runs} runs "
        f"in {outcome.seconds:.1f} s ({outcome.cached_chunks} of {chunks} chunks from the cache)"
    )
    print(summary(outcome.frame, [axis.name for axis in config.axes]))
    if args.figure is not None:
        from pipeline.report.basins_chart import basins_chart
        from pipeline.report.plots import save_figure

        fig = basins_chart(outcome.frame, outcome=args.outcome)
        print(f"wrote {save_figure(fig, args.figure)}", file=sys.stderr)
    return EXIT_OK


def summary(frame, axes: list[str]) -> str:
    """One line per cell: its axis values and every nonzero fraction +- standard error."""
    lines = []
    fractions = [name for name in frame.columns if name.startswith("fraction_") and frame[name].any()]
    for _, row in frame.iterrows():
        where = ", ".join(f"{name} {row[name]:g}" for name in axes)
        parts = ", ".join(
            f"{name[9:]} {row[name]:.3f} +- {row['stderr_' + name[9:]]:.3f}" for name in fractions if row[name] > 0
        )
        lines.append(f"{where}: {parts}")
    return "\n".join(lines)
