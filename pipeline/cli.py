"""``python -m pipeline``: thin argparse front door; every subcommand calls library
functions that tests call too. ``main(argv) -> int`` never lets a traceback reach a
user for bad input: it prints one line and returns 2. A reader that goes away
(``pipeline info R | head``) ends the command quietly with status 141 (128 +
SIGPIPE, what a shell reports for a process killed by SIGPIPE), no traceback.
SIGTERM (``kill``, a batch scheduler's time limit) stops a command as Ctrl-C does:
the same cleanup and message (a sweep says how many chunks it kept), status 143
(128 + SIGTERM; Ctrl-C 130); the handler is set for ``main``'s run only."""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import sys
import threading
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

from pipeline.engines.registry import EngineUnavailable
from pipeline.study.config import SOLVER_DEFAULTS, ConfigError
from pipeline.study.cycle_status import COARSE, TOO_LONG

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
#: The status of a command whose stdout reader went away: 128 + SIGPIPE (13).
EXIT_BROKEN_PIPE = 141
#: The status of a command stopped by Ctrl-C (128 + SIGINT) and by SIGTERM (128 + 15):
#: what a shell reports for a process those signals killed.
EXIT_INTERRUPTED, EXIT_TERMINATED = 128 + signal.SIGINT, 128 + signal.SIGTERM


class UsageError(Exception):
    """Bad command-line input: reported in one line, exit status 2."""


#: The Herrmann-Jong check's sweeps: from the working directory, else from the repository
#: the package lives in (``pipeline.study.verify.config_path``).
HJ_CONFIG = "configs/herrmann_jong.yaml"


#: A value that starts with '-' and that argparse must take as a negative number, not
#: an option: its own integers and decimals, and scientific notation (-1e7, -2.5E-3),
#: which its own rule (before Python 3.13) took for an unknown option.
NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBER  # argparse's rule, as an attribute

    def error(self, message: str) -> None:  # one line instead of usage + message
        # argparse's "invalid choice: 'sweeep' (choose from ...)": add a "did you mean"
        if "invalid choice:" in message and "(choose from" in message:
            import difflib
            import re

            given = re.search(r"invalid choice: '([^']*)'", message)
            options = re.findall(r"'([^']*)'", message.split("(choose from", 1)[1])
            close = difflib.get_close_matches(given[1], options, n=1) if given else []
            message = message.split(" (choose from", 1)[0] + f"; allowed: {', '.join(options)}"
            if close:
                message = f"{message}; did you mean {close[0]!r}?"
        elif "allowed:" not in message:  # argparse's own words name the option, not what it takes
            message = f"{message}; allowed: {_argparse_allowed(message, self.prog)}"
        raise UsageError(f"{self.prog}: error: {message}")


#: What an argparse type error's value must be, by the type's name in its message.
ARGPARSE_TYPES = {"int": "an integer", "float": "a number"}


def _argparse_allowed(message: str, prog: str) -> str:
    """The "allowed:" part of an argparse error: the value's type (invalid int value),
    else the command's help, which lists its arguments and their forms."""
    import re

    kind = re.search(r"invalid (\w+) value", message)
    if kind and kind[1] in ARGPARSE_TYPES:
        return ARGPARSE_TYPES[kind[1]]
    return f"the arguments in `{prog} --help`"


def _json_value(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _print_json(data: dict) -> None:
    print(json.dumps({key: _json_value(value) for key, value in data.items()}, indent=2))


# --------------------------------------------------------------------------- models
# The model is chosen with --model NAME (ziegler | chain), --variant cubic|exact and
# --n-links N. --model cubic / --model exact, the flag's old meaning, still works as
# the legacy spelling of --variant (no model is called cubic or exact).
def _model_choices() -> tuple[str, ...]:
    from pipeline.models import REGISTRY, VARIANTS

    return (*REGISTRY, *VARIANTS)


def add_model_choice(parser: argparse.ArgumentParser, defaults: bool = True) -> None:
    """--model, --variant and --n-links. With ``defaults`` the help names the
    defaults of a point (ziegler, cubic, the model's links); otherwise the sweep file's."""
    from pipeline.models import DEFAULT_MODEL, REGISTRY, VARIANTS

    links = ", ".join(
        f"{name}: {low}" if low == high else f"{name}: {low}..{high}, default {d.default_n_links}"
        for name, d in REGISTRY.items()
        for low, high in [d.n_links_range]
    )
    given = "the sweep file's" if not defaults else None
    parser.add_argument(
        "--model",
        choices=_model_choices(),
        default=None,
        metavar="NAME",
        help=f"{' | '.join(REGISTRY)} (default {given or DEFAULT_MODEL}); "
        + "; ".join(f"{n}: {d.description}" for n, d in REGISTRY.items())
        + "; --model cubic | exact is the legacy spelling of --variant",
    )
    parser.add_argument(
        "--variant",
        choices=VARIANTS,
        default=None,
        help=f"cubic (third-order truncation, the paper's eq. 13) or exact (default {given or 'cubic'})",
    )
    default_links = given or "the model's"
    parser.add_argument(
        "--n-links", type=int, default=None, metavar="N", help=f"links of the model ({links}; default {default_links})"
    )


def model_section(args: argparse.Namespace, command: str) -> dict[str, object]:
    """The ``model:`` section (name, variant, n_links; None: not given) of the flags."""
    from pipeline.models import VARIANTS

    name, variant = args.model, args.variant
    if name in VARIANTS:  # the legacy --model cubic|exact
        if variant is not None and variant != name:
            raise UsageError(
                f"pipeline {command}: error: --model {name} (the legacy spelling of --variant) conflicts with "
                f"--variant {variant}; allowed: one of them"
            )
        name, variant = None, name
    return {"name": name, "variant": variant, "n_links": args.n_links}


def _all_parameters() -> dict[str, tuple[object, tuple[str, ...]]]:
    """Every parameter name of the registered models: (its spec, the models having it)."""
    from pipeline.models import REGISTRY

    found: dict[str, tuple[object, tuple[str, ...]]] = {}
    for model_name, definition in REGISTRY.items():
        for spec in definition.parameters:
            first, owners = found.get(spec.name, (spec, ()))
            found[spec.name] = (first, (*owners, model_name))
    return found


def _parse_assignment(text: str, command: str) -> tuple[str, object]:
    """(NAME, VALUE) of ``--set NAME=VALUE``, VALUE read as YAML by the sweep files'
    loader (a plain 1e-3 is a number, a quoted '5' a string, which a number refuses)."""
    import yaml

    from pipeline.study.config import load_yaml

    name, sep, value = text.partition("=")
    if not sep or not name.strip() or not value.strip():  # "mu=" would silently mean the default
        raise UsageError(f"pipeline {command}: error: --set {text!r}; allowed: NAME=VALUE, e.g. --set q3_0=0.02")
    try:
        parsed = load_yaml(value)
    except yaml.YAMLError:
        parsed = value
    if parsed is None:  # YAML null (null, ~, Null): an override of None would mean "not given"
        raise UsageError(
            f"pipeline {command}: error: command line: --set {text}: null is not a value; allowed: a value "
            f"(to keep the default, leave {name.strip()} out of --set and of the file)"
        )
    return name.strip(), parsed


def _dt_option(text: str | None, command: str) -> float | str | None:
    """--dt: 'auto' (kept as the word), a step in seconds (a float), None (not given)."""
    if text is None or text.strip() == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise UsageError(
            f"pipeline {command}: error: command line: --dt {text!r}; allowed: auto, or a step in seconds > 0"
        ) from None


def _is_initial(name: str) -> bool:
    import re

    return re.fullmatch(r"[qv]\d+_0", name) is not None


# --------------------------------------------------------------------------- simulate
def _add_model_flags(parser: argparse.ArgumentParser) -> None:
    """The two-bar (ziegler) parameter flags with its defaults and --model cubic|exact
    (the variant), as the hopf command reads them."""
    from pipeline.models import get_model

    model = get_model("ziegler")
    for spec in model.parameters:
        unit = f" [{spec.unit}]" if spec.unit else ""
        parser.add_argument(
            f"--{spec.name}",
            type=float,
            default=spec.default,
            help=f"{spec.description}{unit} (default {spec.default:g})",
        )
    parser.add_argument("--model", choices=("cubic", "exact"), default="cubic", help="variant (default cubic)")


def _add_point_flags(parser: argparse.ArgumentParser) -> None:
    """simulate's model flags: --model/--variant/--n-links, one flag per parameter of
    any registered model (default: the chosen model's), --q0/--v0 and --set."""
    from pipeline.models import REGISTRY

    add_model_choice(parser)
    for name, (spec, owners) in _all_parameters().items():
        unit = f" [{spec.unit}]" if spec.unit else ""
        only = "" if len(owners) == len(REGISTRY) else f"; {', '.join(owners)} only"
        parser.add_argument(
            f"--{name.replace('_', '-')}",
            dest=name,
            type=float,
            default=None,
            metavar=name.upper(),
            help=f"{spec.description}{unit} (default {spec.default:g}{only})",
        )
    parser.add_argument(
        "--q0",
        nargs="+",
        type=float,
        default=None,
        metavar="Q",
        help="initial angles q1(0)..qN(0) [rad]: N values, or one for every link (default 0.01 each)",
    )
    parser.add_argument(
        "--v0",
        nargs="+",
        type=float,
        default=None,
        metavar="V",
        help="initial rates q1'(0)..qN'(0) [rad/s]: N values, or one for every link (default 0 each)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="any parameter or initial value of the model, e.g. --set q3_0=0.05 (repeatable; null is refused)",
    )


def _links_of(section: dict[str, object]) -> int:
    """The number of links the flags choose (the model's default when not given)."""
    from pipeline.models import DEFAULT_MODEL, REGISTRY

    if section["n_links"] is not None:
        return int(section["n_links"])  # type: ignore[arg-type]
    return REGISTRY[section["name"] or DEFAULT_MODEL].default_n_links  # type: ignore[index]


def point_inputs(args: argparse.Namespace) -> tuple[dict, dict, dict]:
    """(model section, parameters, initial values) of simulate's flags; None: not given."""
    section = model_section(args, "simulate")
    parameters: dict[str, object] = {name: getattr(args, name) for name in _all_parameters()}
    parameters = {name: value for name, value in parameters.items() if value is not None}
    initial: dict[str, object] = {}
    n_links = _links_of(section)
    for flag, letter in (("q0", "q"), ("v0", "v")):
        given = getattr(args, flag)
        if given is None:
            continue
        if len(given) not in (1, n_links):
            raise UsageError(
                f"pipeline simulate: error: --{flag} takes {n_links} values (one per link) or one for all, "
                f"got {len(given)}"
            )
        values = given * n_links if len(given) == 1 else given
        initial.update({f"{letter}{i}_0": value for i, value in enumerate(values, start=1)})
    for text in args.set:
        name, value = _parse_assignment(text, "simulate")
        target = initial if _is_initial(name) else parameters
        if name in target:
            raise UsageError(f"pipeline simulate: error: {name} given twice (--set {text}); allowed: each value once")
        target[name] = value
    return section, parameters, initial


#: simulate's options for the keys of its one-point config (``api.point_config``):
#: its errors name the option the user typed, not the config key behind it.
SIMULATE_OPTIONS: dict[str, str] = {
    "grid.lam": "--lam",
    "solver.t_end": "--t-end",
    "solver.t_max": "--t-max",
    "solver.dt": "--dt",
    "solver.escape_radius": "--escape-radius",
    "model.name": "--model",
    "model.variant": "--variant",
    "model.n_links": "--n-links",
    "model": "--model / --variant / --n-links",
}


def simulate_option(key: str) -> str:
    """The simulate option behind the config key ``key`` of a ConfigError (e.g.
    grid.lam.values[0] -> --lam, parameters.tip_mass -> --tip-mass, initial.q2_0 ->
    --q0 / --set q2_0); a key no option sets is returned as it is."""
    import re

    base = re.split(r"\[", key, maxsplit=1)[0]
    for prefix in sorted(SIMULATE_OPTIONS, key=len, reverse=True):
        if base == prefix or base.startswith(prefix + "."):
            return SIMULATE_OPTIONS[prefix]
    section, _, name = base.partition(".")
    name = name.split(".")[0]
    if section == "parameters" and name:  # a flag of some model's parameter, else only --set gave it
        return f"--{name.replace('_', '-')}" if name in _all_parameters() else f"--set {name}"
    if section == "initial" and _is_initial(name):
        return f"--{name[0]}0 / --set {name}"
    return key


#: simulate's --engine choices (``engines.registry.ENGINE_NAMES``, not imported to build the parser).
SIMULATE_ENGINES = ("auto", "numpy", "numba")


def cmd_simulate(args: argparse.Namespace) -> int:
    from pipeline.api import point_config, point_files
    from pipeline.study.budget import check_step_budget
    from pipeline.study.figure_files import check_replaceable
    from pipeline.study.single import simulate_point
    from pipeline.study.store import OutputPathError, check_folder

    try:  # before any work
        check_folder(args.out)
    except OutputPathError as err:
        raise UsageError(f"pipeline simulate: error: command line: --out {err}") from None
    section, parameters, initial = point_inputs(args)
    solver = {
        "t_end": args.t_end,
        "t_max": args.t_max,
        "dt": _dt_option(args.dt, "simulate"),
        "escape_radius": args.escape_radius,
        "engine": args.engine,
    }
    try:
        config = point_config(section, parameters, initial, solver)
        trajectory, figure = point_files(config, args.out)
        try:  # the two files it writes, before any work: only its own earlier ones are replaced
            check_replaceable(trajectory, "trajectory", force=args.force)
            check_replaceable(figure, "figure", force=args.force)
        except OutputPathError as err:
            raise UsageError(f"pipeline simulate: error: command line: --out {err}") from None
        check_step_budget(config)  # a refused point compiles nothing
        compile_kernels(config, point=True)
        summary, written, _ = simulate_point(parameters, initial, solver=solver, out_dir=Path(args.out), model=section)
    except ConfigError as err:
        raise UsageError(
            f"pipeline simulate: error: command line: {simulate_option(err.key)}: "
            f"{err.problem.replace('set model.name', 'set --model')}; allowed: {err.allowed}"
        ) from None
    if args.json:
        _print_json(summary)
    else:
        print(
            f"{summary['model_name']} model ({summary['model']}, {summary['n_links']} links), "
            f"lam = {summary['lam']:g}, mu = {summary['mu']:g}, c = {summary['c']:g}: {summary['label']}"
        )
        from pipeline.study.store import columns_for

        units = {name: unit for name, (_, unit, _) in columns_for(None).items()}
        amplitudes = [key for key in summary if key.startswith("amplitude_")]
        for key in (
            *amplitudes,
            "growth_rate",
            "period",
            "escape_time",
            "decay_time",
            "certified",
            "cycle_status",
            "cycle_period",
            "cycle_amplitude",
            "floquet_max",
            "linear_abscissa",
            "t_end_used",
            "dt",
            "engine",
        ):
            value = summary[key]
            shown = f"{value:.10g}" if isinstance(value, float) else str(value)
            unit = "rad" if key.startswith("amplitude_") else units.get(key, "")
            print(f"  {key:16} {shown}{' ' + unit if unit and isinstance(value, float) else ''}")
        for path in written:
            print(f"  wrote {path}")
    return EXIT_OK


# --------------------------------------------------------------------------- boundary
def _flag(name: str) -> str:
    """The command-line flag of the parameter (or option) ``name``: tip_mass -> --tip-mass."""
    return f"--{name.replace('_', '-')}"


def _with_allowed(message: str, section: dict[str, object], command: str = "boundary") -> str:
    """``message`` with an "allowed:" part: the model's range of links when it has none
    (``get_model``'s "takes n_links from 1 to 40, got 99"; ``command``: whose --help
    names the arguments otherwise)."""
    from pipeline.models import DEFAULT_MODEL, REGISTRY

    if "allowed:" in message:
        return message
    definition = REGISTRY.get(str(section["name"] or DEFAULT_MODEL))
    if definition is None:
        return f"{message}; allowed: the arguments in `pipeline {command} --help`"
    low, high = definition.n_links_range
    return f"{message}; allowed: --n-links {low}" if low == high else f"{message}; allowed: --n-links {low} to {high}"


def cmd_boundary(args: argparse.Namespace) -> int:
    """``api.boundary``'s table per number of links (--n-links 2 5 10: one block of
    rows per N, p = N^2 lam), printed: critical loads (flutter or divergence) from the
    eigenvalues and, without --limit, the stable interval's start lam_stable and how
    q = 0 is unstable below it; with --limit the vanishing-damping load lam_0. The
    parameters not given take api.boundary's defaults (mu = 0: the undamped column)."""
    import pandas as pd

    from pipeline.api import UnknownParameterError, boundary
    from pipeline.models import DEFAULT_MODEL

    section = model_section(args, "boundary")
    given = {name[len("param_") :]: value for name, value in vars(args).items()
             if name.startswith("param_") and value is not None}  # fmt: skip
    links = args.n_links or [None]
    repeated = sorted({n for n in links if links.count(n) > 1})
    if repeated:  # each N is one block of rows: twice would print it twice
        raise UsageError(
            f"pipeline boundary: error: command line: --n-links {' '.join(map(str, args.n_links))}: "
            f"{repeated[0]} given twice; allowed: each number of links once"
        )
    blocks = []
    for n_links in links:
        try:
            table = boundary(section["name"] or DEFAULT_MODEL, variant=section["variant"] or "cubic",
                             n_links=n_links, limit=args.limit, **given)  # fmt: skip
        except UnknownParameterError as err:
            raise UsageError(
                f"pipeline boundary: error: {_flag(err.name)} is not a parameter of {err.model}; allowed: {err.allowed}"
            ) from None
        except ConfigError as err:
            flags = ", ".join(_flag(name) for name in err.key.split(", "))
            raise UsageError(
                f"pipeline boundary: error: command line: {flags}: {err.problem}; allowed: {err.allowed}"
            ) from None
        except ValueError as err:  # the model (links outside its range) or the analysis's one-line ParameterError
            raise UsageError(f"pipeline boundary: error: {_with_allowed(str(err), section)}") from err
        table.insert(0, "n_links", _links_of({**section, "n_links": n_links}))
        blocks.append(table)
    frame = pd.concat(blocks, ignore_index=True)
    key, p_key = ("lam_0", "p_0") if args.limit else ("lam_cr", "p_cr")
    axis_names = list(frame.columns[1 : frame.columns.get_loc(key)])
    if not axis_names:  # --limit alone: the damping ratio beta, which lam_0 depends on
        axis_names = ["beta"]
        frame.insert(1, "beta", float(_all_parameters()["beta"][0].default))  # type: ignore[attr-defined]
    rows = {name: frame[name].tolist() for name in frame.columns}
    if args.json:
        print(json.dumps({k: [_json_value(v) for v in vs] for k, vs in rows.items()}))
    else:
        header = [f"{'N':>4}", *(f"{name:>10}" for name in axis_names), f"{key:>14}", f"{p_key:>14}", f"{'kind':>11}"]
        if not args.limit:
            header += [f"{'lam_stable':>14}", f"{'below':>11}"]
        print(" ".join(header))
        for i in range(len(rows[key])):
            cells = [f"{rows['n_links'][i]:4d}", *(f"{rows[name][i]:10.6g}" for name in axis_names)]
            cells += [f"{rows[key][i]:14.9f}", f"{rows[p_key][i]:14.9f}", f"{rows['kind'][i]:>11}"]
            if not args.limit:
                cells += [f"{rows['lam_stable'][i]:14.9f}", f"{rows['below'][i]:>11}"]
            print(" ".join(cells))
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
    "engine": "solver.engine",
}


def set_key(name: str) -> str:
    """The dotted config key of a bare ``--set NAME=...``, as ``pipeline.sweep``'s
    keywords read it (``api.bare_key``: t_end -> solver.t_end, model -> model.name,
    output -> output, q1_0 -> initial.q1_0, mu -> parameters.mu), and any other
    top-level key of a sweep file (a whole section, e.g. solver) as itself."""
    from pipeline.api import bare_key, bare_keys
    from pipeline.study.config import TOP_KEYS

    if name in TOP_KEYS and name not in bare_keys():
        return name
    return bare_key(name)


def _unknown_set(err: ConfigError, bare: Sequence[str]) -> ConfigError:
    """A bare ``--set NAME`` the model does not have: the config's refusal (allowed:
    the model's parameters) also names the other keys ``--set`` takes."""
    if err.key not in bare or "unknown key" not in err.problem:
        return err
    from pipeline.study.config import TOP_KEYS

    return ConfigError(
        err.source, err.key, err.problem,
        f"{err.allowed}; or a top-level key ({', '.join(TOP_KEYS)}), or a dotted key such as solver.t_end",
        err.override, err.shown,
    )  # fmt: skip


def override_origins(args: argparse.Namespace) -> dict[str, str]:
    """Dotted config key -> the command-line words that set it (``--set study=x y``,
    ``--t-end 5``), for the overrides of sweep_overrides(args) that were given."""
    origins = {key: f"--{flag.replace('_', '-')} {getattr(args, flag)}" for flag, key in SWEEP_OVERRIDES.items()}
    origins |= {"model.name": f"--model {args.model}", "model.variant": f"--variant {args.variant}",
                "model.n_links": f"--n-links {args.n_links}", "solver.dt": f"--dt {args.dt}"}  # fmt: skip
    if args.model in ("cubic", "exact"):  # the legacy --model VARIANT
        origins["model.variant"] = f"--model {args.model}"
    for text in args.set:
        key = text.partition("=")[0].strip()
        origins[key if "." in key else set_key(key)] = f"--set {text}"
    return {key: shown_words(words) for key, words in origins.items()}


#: The most characters of the command-line words an error message repeats.
SHOWN_WORDS = 80


def shown_words(text: str, limit: int = SHOWN_WORDS) -> str:
    """Command-line words as an error message repeats them: control characters
    escaped (an ESC would colour the terminal, a newline break the one line) and at
    most ``limit`` characters (a 5,000-digit value is not echoed whole)."""
    safe = "".join(ch if ch.isprintable() else ch.encode("unicode_escape").decode("ascii") for ch in text)
    return safe if len(safe) <= limit else safe[: limit - 3] + "..."


def blame_override(err: ConfigError, args: argparse.Namespace) -> ConfigError:
    """A sweep file's ConfigError that an override of the command line caused, naming
    that override (``command line: --set study=a b: study: ...``) instead of the file,
    whose text is not at fault; any other as it is."""
    origin = override_origins(args).get(err.override) if err.override is not None else None
    if origin is None:
        return err
    return ConfigError(f"command line: {origin}", err.key, err.problem, err.allowed)


def sweep_overrides(args: argparse.Namespace) -> dict[str, object]:
    """The dotted-key config overrides of sweep's flags (None: not given): the
    SWEEP_OVERRIDES flags, --dt (a number, or auto), --model/--variant/--n-links as model.*, and each --set
    KEY=VALUE (a dotted key such as solver.t_end, or a bare parameter / initial value
    name for parameters.NAME / initial.NAME; VALUE is read as YAML)."""
    overrides: dict[str, object] = {key: getattr(args, flag) for flag, key in SWEEP_OVERRIDES.items()}
    overrides.update({f"model.{key}": value for key, value in model_section(args, "sweep").items()})
    overrides["solver.dt"] = _dt_option(args.dt, "sweep")
    for text in args.set:
        key, value = _parse_assignment(text, "sweep")
        if "." not in key:
            key = set_key(key)
        if overrides.get(key) is not None:
            raise UsageError(f"pipeline sweep: error: {key} given twice (--set {text}); allowed: each key once")
        overrides[key] = value
    return overrides


def check_bare_names(args: argparse.Namespace, overrides: Mapping[str, object]) -> None:
    """Refuse a bare ``--set NAME=...`` whose NAME is both a shortcut (``api.bare_keys``,
    a top-level key: dt -> solver.dt, levels, output) and a parameter or initial value
    of the sweep's model (a model of one's own may name a parameter dt): the shortcut
    would shadow the parameter silently. UsageError asking for the full key. The
    model is the file's with the model overrides (a file that does not load is left
    to the load, which says why)."""
    from pipeline.api import bare_keys
    from pipeline.study.config import TOP_KEYS, load_config

    given = [text for text in args.set if "." not in text.partition("=")[0]]
    shortcuts = {*bare_keys(), *TOP_KEYS}
    if not any(text.partition("=")[0].strip() in shortcuts for text in given):
        return
    model_only = {key: value for key, value in overrides.items() if key.startswith("model")}
    try:
        model = load_config(args.config, model_only).model.resolve()
    except ConfigError:
        return
    own = {*model.parameter_names, *model.initial_names}
    for text in given:
        name = text.partition("=")[0].strip()
        if name in shortcuts and name in own:
            section, kind = (
                ("initial", "an initial value") if name in model.initial_names else ("parameters", "a parameter")
            )
            raise UsageError(
                f"pipeline sweep: error: command line: --set {text}: {name} is both {set_key(name)} and {kind} of "
                f"model {model.key}; allowed: the full key, --set {section}.{name}=... or --set {set_key(name)}=..."
            )


def cmd_sweep(args: argparse.Namespace) -> int:
    from pipeline.study.config import check_no_basins, load_config
    from pipeline.study.store import OutputPathError, check_output
    from pipeline.study.sweep import SchedulerUnreachable, run_sweep

    overrides = sweep_overrides(args)
    check_bare_names(args, overrides)
    bare = [set_key(text.partition("=")[0].strip()) for text in args.set if "." not in text.partition("=")[0]]
    try:
        config = load_config(args.config, overrides)
    except ConfigError as err:
        raise blame_override(_unknown_set(err, bare), args) from None
    check_no_basins(config, args.config)
    if config.run.backend == "dask":
        require_distributed("sweep")
    try:  # every output path is checked before any work
        if args.metrics:
            check_output(args.metrics, "metrics", force=args.force, inputs=(args.config, config.output))
        check_output(config.output, "results", force=args.force, inputs=(args.config,), study=config)
        compile_kernels(config, force=args.force)
        outcome = run_sweep(
            config, force=args.force, progress=False if args.quiet else None, inputs=(args.config,), frame=False
        )
    except OutputPathError as err:
        raise UsageError(f"pipeline sweep: error: {err}") from None
    except SchedulerUnreachable as err:  # only a failed connect: a scheduler dying mid-sweep is not a wrong address
        raise UsageError(scheduler_unreachable("sweep", err.address, err.cause)) from None
    counts = ", ".join(f"{label} {count}" for label, count in outcome.label_counts().items() if count)
    print(outcome.summary())
    print(f"labels: {counts}{too_costly(outcome.cycle_statuses)}")
    if args.metrics:
        from pipeline.study.store import write_atomic_bytes

        path = Path(args.metrics)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic_bytes(path, (json.dumps(outcome.metrics(), indent=2) + "\n").encode(), clean_stale=True)
    return EXIT_OK


def too_costly(statuses: Mapping[str, int]) -> str:
    """What the sweep's label line adds about its runs left uncertified because
    shooting them was too costly (``cycle_status`` too_long) and the orbits whose
    refinement was (converged_coarse), counted as the rows were written
    (``SweepOutcome.cycle_statuses``); "" when there are none."""
    count, coarse = int(statuses.get(TOO_LONG, 0)), int(statuses.get(COARSE, 0))
    said = ""
    if count:
        said += (
            f"; {count} not certified, shooting too costly (cycle_status too_long: its Newton would take more "
            "RK4 steps per lane than solver.max_steps)"
        )
    if coarse:
        said += f"; {coarse} orbits at the coarser step, refining them too costly (cycle_status {COARSE})"
    return said


def require_distributed(command: str) -> None:
    """Backend dask needs the ``dask`` extra (distributed); without it, one line
    before any work rather than an ImportError once the chunks are due."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise UsageError(
            f"pipeline {command}: error: --backend / run.backend dask: the distributed package is not installed "
            "(pip install -e '.[dask]'); allowed: loky, threads, sequential, or dask with it installed"
        ) from None


def scheduler_unreachable(command: str, address: str, error: OSError) -> str:
    """The one-line refusal of a dask scheduler address nothing answers at (the
    client's OSError, e.g. "Timed out trying to connect ... after 30 s", or a
    connection closed by the scheduler)."""
    reason = " ".join(str(error).split()) or type(error).__name__
    return (
        f"pipeline {command}: error: --scheduler / run.scheduler {address}: cannot reach the scheduler ({reason}); "
        "allowed: the address of a running dask scheduler (`dask scheduler` prints it), "
        "or no scheduler for a local cluster"
    )


def compile_kernels(config, force: bool = False, *, point: bool = False) -> bool:
    """``study.kernels.compile_kernels`` saying COMPILING on stderr before the work
    starts (before a sweep's progress bar and ETA); True if anything compiled.
    ``force``: the sweep recomputes its cached chunks. ``point``: simulate's one-point
    ``config``, which has no chunk cache (whatever numba's disk cache lacks) and runs
    both kernels even with solver.certify off: the shooting's flow also records the
    trajectory (``single.record_run``)."""
    import dataclasses

    from pipeline.study.kernels import compile_kernels as compile_first

    if point:
        config = dataclasses.replace(config, solver=dataclasses.replace(config.solver, certify=True))
    return compile_first(config, force=force, cache=not point, say=_say)


def _say(text: str) -> None:
    """A note on stderr, flushed at once (before a long compile or a progress bar)."""
    print(text, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- export, info, cache
#: What the results argument of plot, info and export must be.
RESULTS_EXPECTED = "allowed: a results .parquet file written by `pipeline sweep` or `pipeline basins`"


def results_file(command: str, given: str) -> Path:
    """The results argument of ``command`` if it is a file; a directory, a missing
    path or something else is one line naming it and what is expected."""
    path = Path(given)
    if path.is_dir():
        try:
            found = sorted(path.glob("*.parquet"))
        except OSError:
            found = []
        hint = f", e.g. {found[0]}" if found else ""
        raise UsageError(f"pipeline {command}: error: {given}: is a directory; {RESULTS_EXPECTED}{hint}")
    if not path.exists():
        from pipeline.study.store import missing_reason

        raise UsageError(f"pipeline {command}: error: {given}: {missing_reason(path)}; {RESULTS_EXPECTED}")
    if not path.is_file():
        raise UsageError(f"pipeline {command}: error: {given}: not a regular file; {RESULTS_EXPECTED}")
    return path


def cmd_export(args: argparse.Namespace) -> int:
    from pipeline.study.export import export_results
    from pipeline.study.store import OutputPathError, ResultsError

    results = results_file("export", args.results)
    try:
        written = export_results(results, args.to, args.out, force=args.force)
    except OutputPathError as err:
        raise UsageError(f"pipeline export: error: command line: --out {err}") from None
    except (ResultsError, ConfigError) as err:
        raise _results_error("export", err) from None
    except ValueError as err:  # the Dataset refuses the table (e.g. netCDF3 cannot hold a value)
        raise UsageError(f"pipeline export: error: {results}: {' '.join(str(err).split())}") from None
    except RuntimeError as err:  # no netCDF writer installed
        print(f"pipeline export: error: {err}", file=sys.stderr)
        return EXIT_FAILED
    print(f"wrote {written}")
    return EXIT_OK


def cmd_info(args: argparse.Namespace) -> int:
    from pipeline.study.info import info_lines, results_info
    from pipeline.study.store import ResultsError

    results = results_file("info", args.results)
    try:
        info = results_info(results)
    except (ResultsError, ConfigError) as err:
        raise _results_error("info", err) from None
    if args.json:
        print(json.dumps(info, indent=2, default=str))
    else:
        print("\n".join(info_lines(info)))
    return EXIT_OK


#: The results folder `cache` looks in when none is given.
DEFAULT_RESULTS = "results"


def _current_configs(given: list[str]) -> list[Path]:
    """The sweep files whose caches are current: those given, else configs/*.yaml of
    the working directory, else of the repository the package lives in."""
    if given:
        missing = [path for path in given if not Path(path).is_file()]
        if missing:
            from pipeline.study.store import missing_reason

            what = "is a directory" if Path(missing[0]).is_dir() else missing_reason(missing[0])
            raise UsageError(
                f"pipeline cache: error: command line: --config {missing[0]}: {what}; allowed: a sweep file (YAML)"
            )
        return [Path(path) for path in given]
    from pipeline.study.verify import REPOSITORY

    for folder in (Path("configs"), REPOSITORY / "configs"):
        if folder.is_dir():
            return sorted(folder.glob("*.yaml"))
    return []


#: What ``cache list`` says of a cache nothing owns (``cachedir.OWNERS``).
STALE_TEXT = "stale (no current config, no results file here and no config its index names own it)"


def cmd_cache(args: argparse.Namespace) -> int:
    from pipeline.study import cachedir

    if args.action == "list" and (args.older_than is not None or args.dry_run):
        flag = "--older-than" if args.older_than is not None else "--dry-run"
        raise UsageError(f"pipeline cache: error: command line: {flag}: allowed only with clean")
    if args.older_than is not None and not (math.isfinite(args.older_than) and args.older_than >= 0):
        raise UsageError(f"pipeline cache: error: command line: --older-than {args.older_than:g}: allowed: days >= 0")
    folder = args.folder if args.folder is not None else DEFAULT_RESULTS
    try:
        if args.folder is not None or Path(folder).exists():
            cachedir.check_folder(folder)
        root = cachedir.cache_root(folder)
        configs = _current_configs(args.config)
        entries = cachedir.list_caches(folder, configs)  # a broken config is refused here, before any removal
    except cachedir.CacheError as err:
        raise UsageError(f"pipeline cache: error: {err}") from None
    if args.action == "list":
        if not entries:
            missing = " (the folder does not exist)" if not Path(folder).exists() else ""
            print(f"{root}: no chunk caches{missing}")
            return EXIT_OK
        for entry in entries:
            owner = ", ".join(entry.owners) if entry.owners else STALE_TEXT
            print(f"{cachedir.human_size(entry.size):>9}  {cachedir.human_age(entry.age_days()):>8}  "
                  f"{entry.path.name}  {owner}")  # fmt: skip
        stale = [entry for entry in entries if entry.stale]
        print(
            f"{len(entries)} caches, {cachedir.human_size(sum(e.size for e in entries))} in {root}; "
            f"{len(stale)} stale ({cachedir.human_size(sum(e.size for e in stale))}; "
            "`pipeline cache clean` removes them)"
        )
        return EXIT_OK
    result = cachedir.clean(folder, configs, older_than=args.older_than, dry_run=args.dry_run)
    verb = "would remove" if args.dry_run else "removed"
    for entry in result.removed:
        print(f"{verb} {entry.path} ({cachedir.human_size(entry.size)})")
    for entry in result.locked:
        print(f"kept {entry.path}: a running sweep holds it")
    print(
        f"{verb} {len(result.removed)} stale caches ({cachedir.human_size(result.freed)}); "
        f"kept {len(result.kept) + len(result.locked)}"
    )
    return EXIT_OK


# --------------------------------------------------------------------------- plot
#: The --at values that are words, not numbers (the table's model column).
AT_WORDS = ("model",)


def _at_values(items: Sequence[str]) -> dict[str, float | str]:
    """--at NAME=VALUE pairs: a number for an axis, a word for model."""
    at: dict[str, float | str] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise UsageError(f"pipeline plot: error: command line: --at {item!r}: allowed: NAME=VALUE, e.g. kappa=2")
        if name in AT_WORDS:
            at[name] = value
            continue
        try:
            at[name] = float(value)
        except ValueError:
            raise UsageError(
                f"pipeline plot: error: command line: --at {item}: {value!r} is not a number; "
                "allowed: NAME=NUMBER for an axis, e.g. --at kappa=2 (or model=cubic|exact)"
            ) from None
    return at


def _check_figures(paths: Sequence[Path], force: bool, flag: str) -> None:
    """Each figure path may be written (``figure_files.check_replaceable``): before
    any file is saved, so a refusal leaves nothing written."""
    from pipeline.study.figure_files import check_replaceable
    from pipeline.study.store import OutputPathError

    for path in paths:
        try:
            check_replaceable(path, "figure", force=force)
        except OutputPathError as err:
            raise UsageError(f"pipeline plot: error: command line: {flag} {err}") from None


def _figure_flag(args: argparse.Namespace) -> str:
    """The option that chose plot's chart paths (for its messages)."""
    return "--out" if args.out else "--figures-dir" if args.figures_dir else "the default figures folder:"


def _results_error(command: str, err: Exception) -> UsageError:
    """The one-line refusal of a results file that cannot be read: the reader's
    message (it names the file) and, unless it says it, what is expected."""
    message = " ".join(str(err).split())
    if "allowed:" not in message:
        message = f"{message}; {RESULTS_EXPECTED}"
    return UsageError(f"pipeline {command}: error: {message}")


def cmd_plot(args: argparse.Namespace) -> int:
    from pipeline.report.charts import chart_paths
    from pipeline.study.store import OutputPathError, ResultsError, check_folder

    results = results_file("plot", args.results)
    folder = Path(args.figures_dir) if args.figures_dir else None
    at = _at_values(args.at)
    if args.dpi is not None and not (0 < args.dpi <= 2400):
        raise UsageError(f"pipeline plot: error: command line: --dpi {args.dpi:g}: allowed: 0 < dpi <= 2400")
    if args.figsize is not None and not all(0 < v <= 100 for v in args.figsize):
        raise UsageError("pipeline plot: error: command line: --figsize: allowed: two sizes in (0, 100] inches")
    out = Path(args.out) if args.out else None
    if out is not None:  # the first chart's path, before any work (the others follow from it)
        if out.suffix and out.suffix.lower() not in (".png", ".svg", ".pdf"):
            raise UsageError(
                f"pipeline plot: error: command line: --out {out}: allowed: a .png, .svg or .pdf file "
                "(or a name without suffix: --format's)"
            )
        _check_figures(list(chart_paths(results, ["first"], out, args.format).values()), args.force, "--out")
    elif folder is not None:
        try:
            check_folder(folder)
        except OutputPathError as err:
            raise UsageError(f"pipeline plot: error: command line: --figures-dir {err}") from None
    references = {"auto": "auto", "on": True, "off": False}[args.references]
    import warnings

    def note(message, category, filename, lineno, file=None, line=None) -> None:
        """A chart's warning (a line it could not draw, and why) as one line on stderr."""
        kind = "" if issubclass(category, UserWarning) else f"{category.__name__}: "
        print(f"pipeline plot: note: {kind}{' '.join(str(message).split())}", file=sys.stderr)

    try:
        from pipeline.study.store import is_basins_table, read_metadata

        with warnings.catch_warnings():
            warnings.showwarning = note
            if is_basins_table(read_metadata(results)):
                written = _plot_basins(args, results, folder)
            else:
                written = _plot_charts(args, results, folder, at or None, references)
    except ResultsError as err:
        raise _results_error("plot", err) from None
    except ValueError as err:  # the charts' own refusals are one line too
        raise UsageError(f"pipeline plot: error: {' '.join(str(err).split())}") from None
    for path in written:
        print(f"wrote {path}")
    return EXIT_OK


def _plot_charts(
    args: argparse.Namespace, results: Path, folder: Path | None, at: dict | None, references: bool | str
) -> list[Path]:
    """``report.charts.write_charts`` with every chart's path checked once the charts
    (and so their names) are known, before the first is saved: an existing file that
    is not an earlier figure is replaced only with --force."""
    from pipeline.report.charts import write_charts

    # write_charts reads with read_results(grid=True): rows checked against the stored config
    return write_charts(
        results, out=Path(args.out) if args.out else None, fmt=args.format, folder=folder, dpi=args.dpi,
        figsize=tuple(args.figsize) if args.figsize else None, style=args.style, at=at, column=args.column,
        references=references, check=lambda paths: _check_figures(paths, args.force, _figure_flag(args)),
    )  # fmt: skip


def _plot_basins(args: argparse.Namespace, results: Path, folder: Path | None) -> list[Path]:
    """``plot`` of a basins table: its fractions chart (``report.basins_chart``) as
    ``<stem>-basins.<fmt>`` (in the figures folder, or at --out)."""
    from pipeline.report.basins_chart import basins_chart
    from pipeline.report.charts import chart_paths
    from pipeline.report.plots import plot_style, save_figure
    from pipeline.study.basins_file import read_basins_table

    unused = [flag for flag, used in (("--at", args.at), ("--column", args.column),
                                      ("--references", args.references != "auto")) if used]  # fmt: skip
    if unused:
        raise UsageError(
            f"pipeline plot: error: command line: {unused[0]}: not used for a basins table ({results}); "
            "allowed: --out --format --figures-dir --dpi --figsize --style --force"
        )
    table = read_basins_table(results)
    axes = [axis.name for axis in table.config.axes if axis.num > 1]
    if not axes:
        raise ValueError(f"{results}: nothing is swept, so there is no chart to draw")
    rc = {"figure.figsize": tuple(args.figsize)} if args.figsize is not None else {}
    paths = chart_paths(results, ["basins"], Path(args.out) if args.out else None, args.format, folder)
    _check_figures([paths["basins"]], args.force, _figure_flag(args))
    with plot_style(args.style, **rc):
        figure = basins_chart(table.frame, axes=axes[:2], figsize=tuple(args.figsize) if args.figsize else None)
        return [save_figure(figure, paths["basins"], args.format, dpi=args.dpi)]


# --------------------------------------------------------------------------- verify
def cmd_verify(args: argparse.Namespace) -> int:
    if args.check == "pfluger":
        from pipeline.cli_pfluger import verify_command

        return verify_command(args)
    if args.check == "beck":
        from pipeline.study.store import OutputPathError, check_output
        from pipeline.study.verify import beck, beck_report_lines

        if args.config is not None:
            raise UsageError("pipeline verify: error: command line: --config: allowed only with herrmann-jong")

        figure = Path(args.figure) if args.figure else None
        try:  # before any work
            check_output(args.out or "results/beck.json", "metrics")
        except OutputPathError as err:
            raise UsageError(f"pipeline verify: error: command line: --out {err}") from None
        if figure is not None and (figure.suffix not in (".png", ".svg", ".pdf") or figure.is_dir()):
            raise UsageError(
                f"pipeline verify: error: command line: --figure {figure}: allowed: a .png, .svg or .pdf file"
            )
        if figure is not None:
            from pipeline.study.store import check_folder

            try:  # its folder too, before any work (as basins --figure)
                check_folder(figure.expanduser().resolve().parent)
            except OutputPathError as err:
                raise UsageError(
                    f"pipeline verify: error: command line: --figure {figure}: {err}; "
                    "allowed: a .png, .svg or .pdf file in a folder that can be written"
                ) from None
        report = beck(out=Path(args.out or "results/beck.json"), simulate=not args.no_simulation)
        lines = beck_report_lines(report)
        if figure is not None:
            from pipeline.report.charts import beck_chart
            from pipeline.report.plots import save_figure

            lines.append(f"wrote {save_figure(beck_chart(report), figure)}")
    else:
        from pipeline.study.store import OutputPathError, check_output
        from pipeline.study.verify import config_path, herrmann_jong, report_lines

        for flag, value in (("--no-simulation", args.no_simulation), ("--figure", args.figure)):
            if value:
                raise UsageError(f"pipeline verify: error: command line: {flag}: allowed only with beck")
        config = config_path(args.config)
        try:  # before any work
            check_output(args.out or "results/herrmann_jong.json", "metrics", inputs=(config,))
        except OutputPathError as err:
            raise UsageError(f"pipeline verify: error: command line: --out {err}") from None
        report = herrmann_jong(config, out=Path(args.out or "results/herrmann_jong.json"))
        lines = report_lines(report)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print("\n".join(lines))
    return EXIT_OK if report["passed"] else EXIT_FAILED


# --------------------------------------------------------------------------- hopf
def cmd_hopf(args: argparse.Namespace) -> int:
    from pipeline.analysis.hopf import hopf_point
    from pipeline.models import DEFAULT_MODEL, get_model

    section = model_section(args, "hopf")
    try:
        model = get_model(section["name"] or DEFAULT_MODEL, section["variant"] or "cubic", section["n_links"])
    except ValueError as err:  # links outside the model's range (n_links_range)
        raise UsageError(f"pipeline hopf: error: {_with_allowed(str(err), section, 'hopf')}") from err
    fixed = {name[len("param_") :]: value for name, value in vars(args).items()
             if name.startswith("param_") and value is not None}  # fmt: skip
    unknown = sorted(set(fixed) - set(model.parameter_names))
    if unknown:
        raise UsageError(
            f"pipeline hopf: error: --{unknown[0].replace('_', '-')} is not a parameter of {model.key}; "
            f"allowed: {', '.join(n for n in model.parameter_names if n != 'lam')}"
        )
    for name, value in fixed.items():
        spec = model.spec(name)
        if not spec.admits(float(value)):
            raise UsageError(
                f"pipeline hopf: error: command line: --{name.replace('_', '-')} {value!r}; allowed: {spec.allowed()}"
            )
    try:
        point = hopf_point(model, method=args.method, **fixed)
    except (ValueError, TypeError) as err:
        raise UsageError(f"pipeline hopf: error: {err}") from err
    data = point.to_dict()
    if args.json:
        _print_json(data)
    else:  # each value with its unit (hopf.RESULT_UNITS: omega rad/s, l1 1/rad²)
        units = point.units(model)
        for key, value in data.items():
            print(f"{key:20} {value} {units[key]}".rstrip())
    return EXIT_OK


# --------------------------------------------------------------------------- bench
def cmd_bench(args: argparse.Namespace) -> int:
    from pipeline.study.store import OutputPathError, check_output

    if args.out:
        try:  # before the benchmarks (minutes), not after them
            check_output(args.out, "metrics")
        except OutputPathError as err:
            raise UsageError(f"pipeline bench: error: command line: --out {err}") from None
    from pipeline.bench import format_report, run_benchmarks

    report = run_benchmarks(quick=args.quick)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    if args.out:
        from pipeline.study.store import write_atomic_bytes

        path = Path(args.out)
        path.parent.mkdir(parents=True, exist_ok=True)  # check_output allowed a folder to be made
        write_atomic_bytes(path, (json.dumps(report, indent=2) + "\n").encode())
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    from pipeline import __version__

    parser = _Parser(prog="pipeline", description="Stability maps of follower-force columns.")
    parser.add_argument("--version", action="version", version=f"pipeline {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("simulate", help="one parameter point: summary, figure and trajectory")
    _add_point_flags(p)
    p.add_argument("--t-end", type=float, default=400.0, help="s (default 400)")
    p.add_argument("--t-max", type=float, default=None, help="s (default 4 x t-end)")
    p.add_argument("--dt", default="auto", help="s, or auto (default)")
    p.add_argument(
        "--escape-radius", type=float, default=SOLVER_DEFAULTS["escape_radius"], help="rad (default 2 pi, as in sweeps)"
    )
    p.add_argument("--engine", choices=SIMULATE_ENGINES, default=SOLVER_DEFAULTS["engine"],
                   help="auto | numpy | numba: the run, its certification and its recorded trajectory "
                   f"(default {SOLVER_DEFAULTS['engine']}, as a sweep: numba if installed)")  # fmt: skip
    p.add_argument("--out", default="results/simulate", help="output folder (default results/simulate)")
    p.add_argument("--force", action="store_true",
                   help="replace files at the point's names that are not earlier simulate outputs")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(handler=cmd_simulate)

    p = sub.add_parser(
        "boundary",
        help="critical load lam_cr (p_cr = N^2 lam_cr) from the eigenvalues, or the vanishing-damping limit lam_0",
        description="The critical load lam_cr (p_cr = N^2 lam_cr) from the eigenvalues of q = 0, with the stable "
        "interval lam_stable <= lam < lam_cr it ends, at each combination of the parameter values (lists "
        "broadcast together; the others take their defaults, mu 0: the undamped column), or with --limit the "
        "vanishing-damping limit lam_0. With --limit the damping values give the direction in which damping "
        "vanishes (default mu = 1, the other dampers 0).",
    )
    p.add_argument("--model", choices=_model_choices(), default=None, metavar="NAME",
                   help="ziegler (default) | chain; --model cubic | exact: the legacy --variant")  # fmt: skip
    p.add_argument("--variant", choices=("cubic", "exact"), default=None, help="same linearisation (default cubic)")
    p.add_argument("--n-links", nargs="+", type=int, default=None, metavar="N",
                   help="links (chain: 1..40, several for a convergence table: p = N^2 lam)")  # fmt: skip
    for name, (spec, owners) in _all_parameters().items():
        if name == "lam":
            continue
        only = "" if len(owners) > 1 else f"; {', '.join(owners)} only"
        default = "0; with --limit 1" if name == "mu" else f"{spec.default:g}"
        p.add_argument(f"--{name.replace('_', '-')}", dest=f"param_{name}", nargs="+", type=float, default=None,
                       metavar=name.upper(), help=f"{spec.description} (default {default}{only})")  # fmt: skip
    p.add_argument(
        "--limit", action="store_true",
        help="vanishing-damping limit lam_0 = lim lam_cr as the damping (default direction mu) -> 0",
    )  # fmt: skip
    p.add_argument("--json", action="store_true", help="columns as one JSON object")
    p.set_defaults(handler=cmd_boundary)

    p = sub.add_parser("sweep", help="run a YAML sweep into a Parquet table")
    p.add_argument("config", help="sweep file, e.g. configs/lambda_mu.yaml")
    p.add_argument("--out", default=None, help="output Parquet path (default: the file's output)")
    p.add_argument("--n-jobs", type=int, default=None, metavar="N",
                   help="workers, -1 for every core (default: the file's run.n_jobs, or 1)")  # fmt: skip
    p.add_argument("--chunk-size", type=int, default=None, metavar="N",
                   help="trajectories per batch (default: the file's run.chunk_size, or 1024)")  # fmt: skip
    p.add_argument("--backend", default=None, help="loky | threads | sequential | dask (default: the file's, or loky)")
    p.add_argument("--scheduler", default=None, help="dask scheduler address (with --backend dask)")
    p.add_argument("--engine", default=None, help="auto | numpy | numba (default: the file's, or auto)")
    add_model_choice(p, defaults=False)
    p.add_argument("--t-end", type=float, default=None, help="s (default: the file's, or 400)")
    p.add_argument("--t-max", type=float, default=None, help="s (default: the file's, or 4 x t-end)")
    p.add_argument("--dt", default=None, help="s, or auto (default: the file's, or auto)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override any config key, e.g. --set solver.escape_radius=3, --set output=r.parquet or --set mu=0.3 "
        "(a bare name as pipeline.sweep's keywords read it: a top-level key, a solver / run / classifier key, "
        "else parameters.NAME / initial.NAME; VALUE is YAML, null is "
        "refused: leave a key out to keep its default; repeatable)",
    )
    p.add_argument("--force", action="store_true", help="recompute cached chunks")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--metrics", default=None, help="also write label counts as JSON here (for DVC)")
    p.set_defaults(handler=cmd_sweep)

    p = sub.add_parser("plot", help="stability charts of a results file")
    p.add_argument("results", help="results Parquet file")
    p.add_argument("--out", default=None, help="path of the stability map (others beside it)")
    p.add_argument("--format", choices=("png", "svg", "pdf"), default=None,
                   help="chart format (default: the suffix of --out, else png)")  # fmt: skip
    p.add_argument("--figures-dir", default=None, help="folder for the charts (default: figures/ beside the file)")
    p.add_argument("--dpi", type=float, default=None, help="PNG resolution, dots per inch (default: the style's)")
    p.add_argument("--figsize", type=float, nargs=2, metavar=("W", "H"), default=None, help="figure size in inches")
    p.add_argument("--style", choices=("default", "paper"), default="default",
                   help="paper: one journal column, 8 pt (default: default)")  # fmt: skip
    p.add_argument("--at", action="append", default=[], metavar="NAME=VALUE",
                   help="the slice of a sweep over more than two axes, e.g. --at kappa=2 (repeatable)")  # fmt: skip
    p.add_argument("--column", default=None, help="any column of the table to map instead of the label")
    p.add_argument("--force", action="store_true",
                   help="replace existing files at the charts' paths that are not earlier figures")  # fmt: skip
    p.add_argument("--references", choices=("auto", "on", "off"), default="auto",
                   help="lines at the undamped and vanishing-damping loads "
                   "(default auto: if damping is an axis)")  # fmt: skip
    p.set_defaults(handler=cmd_plot)

    p = sub.add_parser(
        "verify", help="reproduce a classical result: herrmann-jong (two bars), beck or pfluger (the chain)"
    )
    p.add_argument("check", choices=("herrmann-jong", "beck", "pfluger"), help="herrmann-jong | beck | pfluger")
    p.add_argument("--config", default=None,
                   help=f"herrmann-jong's sweeps (default {HJ_CONFIG}, here or in the repository)")  # fmt: skip
    p.add_argument(
        "--out",
        default=None,
        help="JSON report (default results/herrmann_jong.json, results/beck.json or results/pfluger.json)",
    )
    p.add_argument("--no-simulation", action="store_true", help="beck: the eigenvalue parts only")
    p.add_argument("--figure", default=None, help="beck: also draw p_N and its limits against N into this file")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(handler=cmd_verify)

    p = sub.add_parser("hopf", help="Hopf bifurcation at the flutter boundary (first Lyapunov coefficient)")
    add_model_choice(p)
    for name, (spec, owners) in _all_parameters().items():
        if name == "lam":
            continue
        only = "" if len(owners) > 1 else f"; {', '.join(owners)} only"
        p.add_argument(f"--{name.replace('_', '-')}", dest=f"param_{name}", type=float, default=None,
                       metavar=name.upper(), help=f"{spec.description} (default {spec.default:g}{only})")  # fmt: skip
    p.add_argument("--method", choices=("analytic", "numeric"), default="analytic",
                   help="derivatives from the generated Taylor pieces (default) or finite differences")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(handler=cmd_hopf)

    p = sub.add_parser("export", help="a results table as netCDF (an xarray Dataset over the grid) or CSV")
    p.add_argument("results", help="results Parquet file")
    p.add_argument("--to", choices=("netcdf", "csv"), required=True, help="format: netcdf (.nc) or csv")
    p.add_argument("--out", default=None, help="output file (default: beside the results, .nc or .csv)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing file that is not an earlier export of this pipeline")  # fmt: skip
    p.set_defaults(handler=cmd_export)

    p = sub.add_parser("info", help="what a results file holds and how it was computed")
    p.add_argument("results", help="results Parquet file")
    p.add_argument("--json", action="store_true", help="print it as one JSON object")
    p.set_defaults(handler=cmd_info)

    p = sub.add_parser("cache", help="list or clean the chunk caches of finished sweeps (<results>/.cache)")
    p.add_argument("action", choices=("list", "clean"), help="list: size, age and owner of each; clean: remove stale")
    p.add_argument("folder", nargs="?", default=None, help=f"results folder or its .cache (default {DEFAULT_RESULTS})")
    p.add_argument("--config", action="append", default=[], metavar="FILE",
                   help="a sweep file whose cache is current (repeatable; default configs/*.yaml)")  # fmt: skip
    p.add_argument("--older-than", type=float, default=None, metavar="DAYS",
                   help="clean: only stale caches not touched for DAYS days (default: every stale one)")  # fmt: skip
    p.add_argument("--dry-run", action="store_true", help="clean: say what would be removed, remove nothing")
    p.set_defaults(handler=cmd_cache)

    p = sub.add_parser("bench", help="throughput benchmarks")
    p.add_argument("--quick", action="store_true", help="a small workload (for tests)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--out", default=None, help="also write the JSON report there (e.g. benchmarks/<date>.json)")
    p.set_defaults(handler=cmd_bench)
    from pipeline import cli_basins  # issue 12: basin-stability fractions

    cli_basins.add_parser(sub)
    from pipeline import cli_pfluger  # issue 12: the Pflüger column, l1 scan, umbrella

    cli_pfluger.add_parser(sub)
    return parser


#: Commands that solve for the load lam, so a --lam would be ignored.
SOLVE_FOR_LAM = ("hopf", "boundary")


def unused_options(command: str, unused: Sequence[str]) -> str:
    """The one-line refusal of command-line words that ``command`` does not use."""
    why = ""
    if command in SOLVE_FOR_LAM and any(word.split("=")[0] == "--lam" for word in unused):
        why = f" (the load lam is what {command} solves for)"
    return (
        f"pipeline {command}: error: command line: {' '.join(unused)}: not an option of {command}{why}; "
        f"allowed: the options in `pipeline {command} --help`"
    )


def _stdout_gone() -> int:
    """stdout's reader has gone away (``pipeline info R | head``): point stdout at
    /dev/null so that nothing more (the interpreter's final flush included) raises,
    and return EXIT_BROKEN_PIPE. Output files are unaffected: they are written
    through temporaries and renamed before anything is printed about them."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # no real descriptor (a test's capture)
        pass
    return EXIT_BROKEN_PIPE


#: Commands that keep no chunks: Ctrl-C there says only that it was interrupted.
NO_CHUNKS = ("simulate", "boundary", "plot", "hopf", "export", "info", "cache")
#: What Ctrl-C says of a command whose chunks it cannot count.
INTERRUPTED_CHUNKS = "pipeline: interrupted; finished chunks are kept and a rerun resumes"


def interrupted_text(args: argparse.Namespace | None) -> str:
    """What Ctrl-C says: for a sweep, how many of its chunks its cache keeps (a rerun
    resumes from them: ``cachedir.kept_chunks``), 'kept 5 of 20 chunks'; for a
    command that keeps none, only that it was interrupted."""
    command = getattr(args, "command", None)
    if command is None or command in NO_CHUNKS:
        return "pipeline: interrupted"
    if command != "sweep":
        return INTERRUPTED_CHUNKS
    try:
        from pipeline.study.cachedir import kept_chunks
        from pipeline.study.config import load_config

        kept, total = kept_chunks(load_config(args.config, sweep_overrides(args)))
    except (UsageError, ConfigError, OSError, ValueError, ImportError, AttributeError):
        return INTERRUPTED_CHUNKS
    except KeyboardInterrupt:  # a second Ctrl-C while counting (a model still deriving): no count
        return INTERRUPTED_CHUNKS
    of = f" of {total}" if total is not None else ""
    plural = "" if (total if total is not None else kept) == 1 else "s"
    resumes = "a rerun resumes from them" if kept else "a rerun starts afresh"
    return f"pipeline: interrupted; kept {kept}{of} chunk{plural}; {resumes}"


class Terminated(KeyboardInterrupt):
    """SIGTERM during a command (``sigterm_interrupts``): a KeyboardInterrupt, so it
    takes Ctrl-C's path (the worker pool closed, the cache lock released, the kept
    chunks counted), told apart only for the exit status (EXIT_TERMINATED)."""


@contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """While inside: SIGTERM raises ``Terminated`` in the main thread, as Ctrl-C raises
    KeyboardInterrupt (by default SIGTERM ends the process at once: no message, no
    cleanup). The previous handler is restored on leaving. Only the command line
    (``main``) uses it: a library call (``run_sweep``, ``pipeline.sweep``) sets no
    handler. Outside the main thread (where Python cannot set handlers), or where
    SIGTERM is ignored (SIG_IGN, inherited or set by the caller), a no-op."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) is signal.SIG_IGN:
        yield  # a caller that ignores SIGTERM (nohup-like wrappers) keeps ignoring it
        return

    def terminated(signum: int, frame: object) -> None:
        raise Terminated(signum)

    previous = signal.signal(signal.SIGTERM, terminated)
    try:
        yield
    finally:  # None: a handler not set from Python; the default is what it did
        signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line ``argv`` (default sys.argv[1:]); returns the exit status."""
    with sigterm_interrupts():
        return _main(argv)


def _main(argv: Sequence[str] | None) -> int:
    """``main`` inside its SIGTERM handler."""
    from pipeline.study.store import SourceDateEpochError, pinned_epoch

    try:
        pinned_epoch()  # first: scipy's import of numpy.f2py reads it too, with a traceback
    except SourceDateEpochError as err:
        print(f"pipeline: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    args = None
    try:
        args, unused = build_parser().parse_known_args(argv)
        if unused:
            raise UsageError(unused_options(args.command, unused))
        status = args.handler(args)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
        return status
    except BrokenPipeError:
        return _stdout_gone()
    except SystemExit:  # --help, --version: printed, then argparse exits
        try:
            sys.stdout.flush()
        except BrokenPipeError:
            _stdout_gone()
            raise SystemExit(EXIT_BROKEN_PIPE) from None
        raise
    except (UsageError, ConfigError, EngineUnavailable) as err:
        message = str(err)
        print(message if message.startswith("pipeline") else f"pipeline: error: {message}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as err:  # Ctrl-C, or SIGTERM (Terminated)
        print(interrupted_text(args), file=sys.stderr)
        return EXIT_TERMINATED if isinstance(err, Terminated) else EXIT_INTERRUPTED
    except OSError as err:
        # A path the commands did not check up front (a figure, a metrics file) that
        # cannot be written: one line, never a traceback. Outputs are written through
        # temporary names, so nothing half-written is left at the path.
        from pipeline.study.store import FolderNotWritable

        if isinstance(err, FolderNotWritable):  # its text names the output and its folder
            print(f"pipeline: error: {err}", file=sys.stderr)
            return EXIT_USAGE
        if err.filename is None:
            raise
        print(f"pipeline: error: {err.filename}: cannot write ({err.strerror})", file=sys.stderr)
        return EXIT_USAGE
