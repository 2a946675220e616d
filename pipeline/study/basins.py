"""Basin stability inside a sweep: per grid cell, the fraction of K sampled initial
states that reach each outcome, with its binomial standard error.

This is what Attractors.jl's ``basins_fractions`` and bSTAB compute for one system,
done for every cell of a sweep grid. For every grid point ``p`` the K initial states
are drawn by ``numpy.random.default_rng([seed, p])`` (so a cell's samples depend on
the seed and its index only, never on chunking or on the other cells), from

* ``box``: uniform in [low, high] for each named initial value, or
* ``normal``: normal with [mean, standard deviation] for each named initial value,
  truncated at NORMAL_REACH = 6 standard deviations (a draw beyond, 2e-9 of them, is
  clipped there); |mean| + 6 sd must lie within pi rad (rad/s: INITIAL_RATE_LIMIT)
  and, for an angle, within solver.escape_radius, or the file is refused.

The names are initial values of the model (q1_0..qN_0 rad, v1_0..vN_0 rad/s); every
initial value not named keeps its grid-axis or fixed value. Each sample is one
ordinary run of ``pipeline.study.simulate.run_batch`` (same solver, classifier and
labels as a sweep). Sample k of a cell is the k-th row of a (K, d) draw, so raising K
keeps the first samples and adds new ones.

Per cell the table holds the grid axes, ``point``, ``samples`` (K) and for every label
L of ``pipeline.classification.classify.LABELS`` ``fraction_L`` (count / K) and
``stderr_L`` = sqrt(fraction_L (1 - fraction_L) / K), the binomial standard error of
the fraction (0 when every sample or none reaches L: then it says nothing about the
true fraction beyond "below about 3 / K", the rule of three).

The YAML section (top level, beside ``grid``)::

    basins: {samples: 64, seed: 1, box: {q1_0: [-1.0, 1.0], q2_0: [-1.0, 1.0]}}
    basins: {samples: 64, seed: 1, normal: {q1_0: [0.0, 0.3]}}

``chunk_size`` (runs per batch, default CHUNK_TRAJECTORIES; a batch may split a cell's
samples) bounds memory and never changes the numbers: each run depends on its own
inputs only, and a cell's counts are summed over the batches. Runs go through ``run.n_jobs`` threads of this process
(the numba kernel releases the GIL); ``run.backend`` is not used.

``basins_study`` keeps every finished batch as a checksummed chunk file
(``pipeline.study.chunks``) in ``<output dir>/.cache/<stem>-basins-<key>/``: a study
stopped by Ctrl-C resumes with the batches it had not finished (see "chunk cache" below).
"""

from __future__ import annotations

import io
import json
import math
import os
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import yaml

from pipeline import __version__
from pipeline.classification.classify import LABELS
from pipeline.models import Model
from pipeline.models.spec import state_unit
from pipeline.study.config import (
    INITIAL_ANGLE_LIMIT,
    INITIAL_RATE_LIMIT,
    ConfigError,
    SweepConfig,
    config_from_dict,
    dump_yaml,
    load_yaml,
)

#: Default samples per cell: a fraction's standard error is at most 0.5 / sqrt(K) = 0.0625.
DEFAULT_SAMPLES = 64
#: Most samples per cell (a cell's batch must fit in memory several times over).
MAX_SAMPLES = 1_000_000
#: Most trajectories of the whole study (grid points x samples).
MAX_TRAJECTORIES = 20_000_000
#: Trajectories per batch by default: memory per batch is a few kB per trajectory.
CHUNK_TRAJECTORIES = 4096
#: Batches per worker at least (when each still holds MIN_BATCH_TRAJECTORIES): a
#: finished batch is what an interrupted study keeps, so a study of two batches
#: (one per worker) would keep nothing of a Ctrl-C.
BATCHES_PER_WORKER = 8
#: ... but no batch smaller than this many trajectories by that rule (the vectorised
#: kernel's lanes stay full).
MIN_BATCH_TRAJECTORIES = 128
#: Keys of the ``basins`` section.
BASINS_KEYS: tuple[str, ...] = ("samples", "seed", "box", "normal", "chunk_size")
#: Distributions: the section key that states each.
DISTRIBUTIONS: tuple[str, ...] = ("box", "normal")
#: Largest seed (numpy SeedSequence takes any non-negative integer; this keeps it plain).
MAX_SEED = 2**63 - 1
#: Version of the basins table layout, stored in the file metadata beside the config.
BASINS_SCHEMA_VERSION = 2
#: The ``kind`` entry of a basins file's pipeline metadata.
BASINS_KIND = "basins"
#: A normal distribution's reach: |mean| + NORMAL_REACH sd must lie within the initial
#: values' limit (pi rad, INITIAL_RATE_LIMIT rad/s) and, for angles, within
#: solver.escape_radius. Beyond 6 sd lies a fraction 2e-9 of the draws; those (if
#: ever drawn) are clipped to mean +- NORMAL_REACH sd (``sample_initial``).
NORMAL_REACH = 6.0

_FORMS = (
    "{samples: K, seed: S, box: {NAME: [low, high], ...}} or {samples: K, seed: S, normal: {NAME: [mean, sd], ...}}"
)


@dataclass(frozen=True)
class BasinsConfig:
    """Validated basin-stability settings.

    samples      K >= 1 initial states per grid cell
    seed         integer >= 0; cell p draws with numpy default_rng([seed, p])
    distribution "box" (uniform in [low, high]) or "normal" ([mean, sd], sd >= 0)
    ranges       ((name, a, b), ...) in the model's order of initial names: (low, high)
                 for a box, (mean, sd) for a normal distribution; units rad, rad/s
    chunk_size   trajectories per batch (memory only, never the numbers)
    """

    samples: int = DEFAULT_SAMPLES
    seed: int = 0
    distribution: str = "box"
    ranges: tuple[tuple[str, float, float], ...] = ()
    chunk_size: int = CHUNK_TRAJECTORIES
    source: str = field(default="<dict>", compare=False)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(name for name, _, _ in self.ranges)

    @classmethod
    def from_mapping(cls, mapping: object, source: str = "<dict>", model: Model | None = None) -> BasinsConfig:
        """Validate the ``basins`` section ``mapping`` of the file ``source`` (named in
        messages). With ``model`` the names must be its initial values (else any
        q<i>_0 / v<i>_0). Raises ConfigError (one line: file, key, allowed values)."""
        if not isinstance(mapping, Mapping):
            raise ConfigError(source, "basins", f"must be a mapping, got {_show(mapping)}", _FORMS)
        for key in mapping:
            if key not in BASINS_KEYS:
                raise ConfigError(source, f"basins.{_key(key)}", f"unknown key {_show(key)}", ", ".join(BASINS_KEYS))
        samples = _integer(source, "basins.samples", mapping.get("samples", DEFAULT_SAMPLES), 1, MAX_SAMPLES)
        seed = _integer(source, "basins.seed", mapping.get("seed", 0), 0, MAX_SEED)
        chunk_size = _integer(source, "basins.chunk_size", mapping.get("chunk_size", CHUNK_TRAJECTORIES), 1, 10**9)
        given = [key for key in DISTRIBUTIONS if mapping.get(key) is not None]
        if len(given) != 1:
            problem = "both box and normal given" if given else "no box or normal given"
            raise ConfigError(source, "basins", problem, f"exactly one distribution: {_FORMS}")
        distribution = given[0]
        section = mapping[distribution]
        key = f"basins.{distribution}"
        pair = "[low, high] with low <= high" if distribution == "box" else "[mean, sd] with sd >= 0"
        if not isinstance(section, Mapping) or not section:
            raise ConfigError(source, key, f"must be a non-empty mapping, got {_show(section)}", f"NAME: {pair}")
        allowed = model.initial_names if model is not None else None
        ranges: dict[str, tuple[float, float]] = {}
        for name, value in section.items():
            where = f"{key}.{_key(name)}"
            if not isinstance(name, str) or not _is_initial_name(name, allowed):
                names = ", ".join(allowed) if allowed else "q<i>_0 (rad), v<i>_0 (rad/s)"
                raise ConfigError(source, where, f"unknown initial value {_show(name)}", names)
            limit = INITIAL_ANGLE_LIMIT if name.startswith("q") else INITIAL_RATE_LIMIT
            unit = state_unit(name)
            rule = f"{pair}, finite numbers within +-{limit:g} {unit}"
            if distribution == "normal":
                rule = f"[mean, sd], finite, sd >= 0 and |mean| + {NORMAL_REACH:g} sd within +-{limit:g} {unit}"
            if not isinstance(value, (list, tuple)) or len(value) != 2:
                raise ConfigError(source, where, f"must be a pair, got {_show(value)}", rule)
            a, b = (_number(source, f"{where}[{i}]", v, rule) for i, v in enumerate(value))
            if distribution == "box":
                if a > b:
                    raise ConfigError(source, where, f"low {a:g} > high {b:g}", rule)
                bad = max(abs(a), abs(b)) > limit
            else:
                if b < 0:
                    raise ConfigError(source, where, f"standard deviation {b:g} < 0", rule)
                if abs(a) + NORMAL_REACH * b > limit:
                    raise ConfigError(
                        source, where, f"mean {a:g} +- {NORMAL_REACH:g} sd {b:g} reaches "
                        f"{abs(a) + NORMAL_REACH * b:g} {unit}, beyond +-{limit:g} {unit}", rule,
                    )  # fmt: skip
                bad = False
            if bad:
                raise ConfigError(source, where, f"beyond +-{limit:g} {unit}", rule)
            ranges[name] = (a, b)
        order = allowed or tuple(sorted(ranges))
        ordered = tuple((name, *ranges[name]) for name in order if name in ranges)
        return cls(samples, seed, distribution, ordered, chunk_size, source)

    def to_dict(self) -> dict[str, Any]:
        """The section as a file gives it; ``from_mapping`` of it gives the same settings."""
        return {
            "samples": self.samples,
            "seed": self.seed,
            self.distribution: {name: [a, b] for name, a, b in self.ranges},
            "chunk_size": self.chunk_size,
        }

    def with_values(self, source: str = "command line", **values: object) -> BasinsConfig:
        """The same settings with ``values`` (e.g. samples=, seed=; None: not given)
        replaced, validated again; a problem names ``source``."""
        given = {key: value for key, value in values.items() if value is not None}
        if not given:
            return self
        for key in given:
            if key not in BASINS_KEYS:
                raise ConfigError(source, f"basins.{key}", f"unknown key {key!r}", ", ".join(BASINS_KEYS))
        merged = {**self.to_dict(), **given}
        checked = BasinsConfig.from_mapping(merged, source)
        return BasinsConfig(
            checked.samples, checked.seed, self.distribution, self.ranges, checked.chunk_size, self.source
        )

    def check(self, config: SweepConfig) -> None:
        """Refuse (ConfigError) settings that do not fit the sweep ``config``: a name
        that is not an initial value of its model or is also a grid axis, a box or
        a mean outside solver.escape_radius, too many trajectories."""
        label = str(config.source or self.source)
        model = config.model.resolve()
        axes = {axis.name for axis in config.axes}
        key = f"basins.{self.distribution}"
        for name, a, b in self.ranges:
            if name not in model.initial_names:
                raise ConfigError(
                    label, f"{key}.{name}", f"not an initial value of {model.key}", ", ".join(model.initial_names)
                )
            if name in axes:
                raise ConfigError(
                    label, f"{key}.{name}", f"{name} is also a grid axis (grid.{name})",
                    "each initial value either sampled or a grid axis, not both",
                )  # fmt: skip
            box = self.distribution == "box"
            reach = max(abs(a), abs(b)) if box else abs(a) + NORMAL_REACH * b
            if name.startswith("q") and reach > config.solver.escape_radius:
                what = f"{reach:g} rad" if box else f"mean {a:g} +- {NORMAL_REACH:g} sd {b:g} reaches {reach:g} rad, it"
                rule = f"|{name}| <= solver.escape_radius" if box else (
                    f"|mean| + {NORMAL_REACH:g} sd <= solver.escape_radius")  # fmt: skip
                raise ConfigError(
                    label, f"{key}.{name}", f"{what} is outside solver.escape_radius "
                    f"{config.solver.escape_radius:g} rad (those runs would escape at once)", rule,
                )  # fmt: skip
        total = config.n_points * self.samples
        if total > MAX_TRAJECTORIES:
            raise ConfigError(
                label, "basins.samples", f"{config.n_points} grid points x {self.samples} samples = {total} runs",
                f"at most {MAX_TRAJECTORIES:,} runs in all",
            )  # fmt: skip


def _is_initial_name(name: str, allowed: tuple[str, ...] | None) -> bool:
    if allowed is not None:
        return name in allowed
    return len(name) > 3 and name[0] in "qv" and name.endswith("_0") and name[1:-2].isdigit()


def _key(name: object) -> str:
    """A key as a message names it: a short string as written, anything else shown."""
    return name if isinstance(name, str) and len(name) <= 60 and name.isprintable() else _show(name)


def _show(value: object, limit: int = 60) -> str:
    text = repr(value) if not isinstance(value, str) else repr(value[: limit + 1])
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _integer(source: str, key: str, value: object, low: int, high: int) -> int:
    allowed = f"an integer from {low:,} to {high:,}"
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(source, key, f"must be an integer, got {_show(value)}", allowed)
    if not low <= int(value) <= high:
        raise ConfigError(source, key, f"must be from {low:,} to {high:,}, got {int(value):,}", allowed)
    return int(value)


def _number(source: str, key: str, value: object, allowed: str) -> float:
    if isinstance(value, str):  # as the sweep configs: a quoted '0.5' is a typo, not a number
        raise ConfigError(source, key, f"must be a number, not a string: got {_show(value)}", allowed)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        raise ConfigError(source, key, f"must be a number, got {_show(value)}", allowed)
    try:
        number = float(value)
    except (ValueError, OverflowError):
        raise ConfigError(source, key, f"must be a number, got {_show(value)}", allowed) from None
    if not math.isfinite(number):
        raise ConfigError(source, key, f"must be finite, got {_show(value)}", allowed)
    return number


# --------------------------------------------------------------------------- loading


def load_basins(
    path: str | os.PathLike, overrides: Mapping[str, object] | None = None
) -> tuple[SweepConfig, BasinsConfig]:
    """The sweep config and the ``basins`` section of the YAML file ``path``
    (``overrides``: dotted keys of the sweep config, as ``load_config`` takes).
    Works whether or not ``pipeline.study.config`` knows the ``basins`` key."""
    from pipeline.study import config as config_module

    label = str(path)
    if "basins" in config_module.TOP_KEYS:  # the loader hook is in: it parses the section itself
        config = config_module.load_config(path, overrides)
        section = getattr(config, "basins", None)
        if section is None:
            raise ConfigError(label, "basins", "no basins section", _FORMS)
        section.check(config)
        return config, section
    try:
        data = load_yaml(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc)
        raise ConfigError(label, "<file>", f"cannot read it: {reason}", "a readable UTF-8 YAML file") from None
    except yaml.YAMLError as exc:
        problem = " ".join(str(getattr(exc, "problem", None) or exc).split())[:80]
        raise ConfigError(label, "<file>", f"invalid YAML: {problem}", "a bounded YAML mapping") from None
    if not isinstance(data, Mapping):
        raise ConfigError(
            label, "<top level>", f"must be a mapping, got {_show(data)}", "a mapping with 'grid' and 'basins'"
        )
    if data.get("basins") is None:
        raise ConfigError(label, "basins", "no basins section", _FORMS)
    rest = {key: value for key, value in data.items() if key != "basins"}
    config = config_from_dict(rest, label, overrides)
    config = _with_source(config, Path(path))
    basins = BasinsConfig.from_mapping(data["basins"], label, config.model.resolve())
    basins.check(config)
    return config, basins


def _with_source(config: SweepConfig, path: Path) -> SweepConfig:
    from dataclasses import replace

    return replace(config, source=path)


# --------------------------------------------------------------------------- sampling


def sample_initial(basins: BasinsConfig, point: int) -> dict[str, np.ndarray]:
    """The ``basins.samples`` sampled values (name -> (K,) array) of grid point
    ``point``: row k of a (K, d) draw of ``default_rng([seed, point])``."""
    rng = np.random.default_rng([basins.seed, int(point)])
    k, d = basins.samples, len(basins.ranges)
    if basins.distribution == "box":
        unit = rng.random((k, d))
        low = np.array([a for _, a, _ in basins.ranges])
        high = np.array([b for _, _, b in basins.ranges])
        draws = low + (high - low) * unit
    else:
        mean = np.array([a for _, a, _ in basins.ranges])
        sd = np.array([b for _, _, b in basins.ranges])
        # clipped at NORMAL_REACH sd, inside the limits the config was checked against
        draws = mean + sd * np.clip(rng.standard_normal((k, d)), -NORMAL_REACH, NORMAL_REACH)
    return {name: draws[:, j] for j, name in enumerate(basins.names)}


def basin_inputs(config: SweepConfig, basins: BasinsConfig, points: np.ndarray) -> dict[str, np.ndarray]:
    """Every parameter and initial value of each run of the grid points ``points``:
    each point's values repeated K times, the sampled names replaced by its samples
    (point-major: the runs of point i are rows i*K .. i*K + K - 1)."""
    from pipeline.study.grid import grid_values

    values = grid_values(config, points=points)
    k = basins.samples
    runs = {name: np.repeat(array, k) for name, array in values.items()}
    for i, point in enumerate(points):
        for name, draws in sample_initial(basins, int(point)).items():
            runs[name][i * k : (i + 1) * k] = draws
    return runs


# --------------------------------------------------------------------------- running


def standard_error(fraction: np.ndarray, samples: int | np.ndarray) -> np.ndarray:
    """Binomial standard error sqrt(p (1 - p) / K) of a fraction p of K samples."""
    p = np.asarray(fraction, dtype=np.float64)
    return np.sqrt(p * (1.0 - p) / np.asarray(samples, dtype=np.float64))


def label_counts(labels: np.ndarray, point: np.ndarray, n_points: int) -> np.ndarray:
    """(n_points, len(LABELS)) counts of each label per grid point from the runs'
    ``labels`` and their grid ``point`` indices (0 .. n_points - 1)."""
    code = {label: i for i, label in enumerate(LABELS)}
    codes = np.array([code[str(label)] for label in labels], dtype=np.int64)
    counts = np.zeros((n_points, len(LABELS)), dtype=np.int64)
    np.add.at(counts, (np.asarray(point, dtype=np.int64), codes), 1)
    return counts


def fractions(counts: np.ndarray, samples: int) -> dict[str, np.ndarray]:
    """``fraction_L`` = count / K and ``stderr_L`` (binomial) for every label L."""
    columns: dict[str, np.ndarray] = {}
    for i, label in enumerate(LABELS):
        fraction = counts[:, i] / samples
        columns[f"fraction_{label}"] = fraction
        columns[f"stderr_{label}"] = standard_error(fraction, samples)
    return columns


def fraction_columns(labels: np.ndarray, n_points: int, samples: int) -> dict[str, np.ndarray]:
    """``fraction_L`` and ``stderr_L`` for every label L from the (n_points * K,)
    point-major labels of the runs."""
    point = np.repeat(np.arange(n_points), samples)
    return fractions(label_counts(labels, point, n_points), samples)


def run_inputs(config: SweepConfig, basins: BasinsConfig, start: int, stop: int) -> tuple[np.ndarray, dict]:
    """The grid point of each run ``start <= r < stop`` of the whole study (run r is
    sample r % K of point r // K) and every parameter and initial value of those runs."""
    from pipeline.study.grid import grid_values

    k = basins.samples
    run = np.arange(start, stop, dtype=np.int64)
    point, sample = run // k, run % k
    first = int(point[0])
    points = np.arange(first, int(point[-1]) + 1, dtype=np.int64)
    values = grid_values(config, points=points)
    runs = {name: array[point - first] for name, array in values.items()}
    for p in points:
        mine = point == p
        for name, draws in sample_initial(basins, int(p)).items():
            runs[name][mine] = draws[sample[mine]]
    return point, runs


def _run_labels(
    config: SweepConfig, basins: BasinsConfig, start: int, stop: int
) -> tuple[np.ndarray, dict, np.ndarray]:
    """Run the study's runs start..stop - 1: their grid points, inputs and labels."""
    from dataclasses import replace

    from pipeline.engines.registry import resolve_engine
    from pipeline.study.grid import batch_inputs
    from pipeline.study.simulate import run_batch

    model = config.model.resolve()
    point, runs = run_inputs(config, basins, start, stop)
    params, y0 = batch_inputs(model, runs)
    solver = replace(config.solver, engine=resolve_engine(config.solver.engine))
    labels = run_batch(model, params, y0, solver, config.classifier)["label"]
    return point, runs, np.asarray(labels).astype(str)


def _run_range(config: SweepConfig, basins: BasinsConfig, start: int, stop: int) -> np.ndarray:
    """The label counts per grid point (n_points, len(LABELS)) of runs start..stop - 1."""
    point, _, labels = _run_labels(config, basins, start, stop)
    return label_counts(labels, point, config.n_points)


def run_batches(n_points: int, basins: BasinsConfig, workers: int = 1) -> list[tuple[int, int]]:
    """The study's runs (n_points x K, point-major) cut into [start, stop) ranges of
    at most ``chunk_size`` runs (a range may split a point's samples), and into at
    least BATCHES_PER_WORKER x ``workers`` ranges while each keeps
    MIN_BATCH_TRAJECTORIES runs (what a Ctrl-C keeps is the finished ranges)."""
    total = n_points * basins.samples
    spread = max(MIN_BATCH_TRAJECTORIES, math.ceil(total / (BATCHES_PER_WORKER * max(1, workers))))
    size = max(1, min(basins.chunk_size, spread))
    return [(a, min(a + size, total)) for a in range(0, total, size)]


# --------------------------------------------------------------------------- chunk cache
#
# A basins study keeps each finished batch of runs as a chunk file of
# ``pipeline.study.chunks`` (claim, SHA-256 of the body, Arrow IPC body) in
# ``<output dir>/.cache/<stem>-basins-<key>/``, so an interrupted study resumes with
# the batches it has not finished. A chunk holds per run: ``run`` (its index in the
# study), ``point``, the sampled initial values and ``label``. The claim's "points"
# are the run indices; the key covers the sweep's cache key (model, grid, fixed
# values, solver, classifier, engine, numeric code), the sampling settings and this
# module's code. On reading, everything is checked: the claim and checksum
# (``read_chunk``), the columns, run and point indices and every sampled value against
# a fresh draw, the labels against LABELS. A file that fails is said on stderr (one
# line), removed and its batch recomputed. Batch boundaries depend on chunk_size and
# the number of workers (run.n_jobs), so a rerun with other ones computes afresh.

#: Cache folder beside the output (as the sweep's, ``sweep.CACHE_FOLDER``) and the infix of a basins cache.
BASINS_CACHE_INFIX = "basins"


def basins_cache_key(config: SweepConfig, basins: BasinsConfig) -> str:
    """SHA-256 (hex) of what a basins chunk's numbers depend on (see above)."""
    import hashlib

    from pipeline.study.sweep import cache_key

    sampling = {k: v for k, v in basins.to_dict().items() if k != "chunk_size"}
    parts = (
        cache_key(config),
        json.dumps(sampling, sort_keys=True),
        hashlib.sha256(Path(__file__).read_bytes()).hexdigest(),
    )
    return hashlib.sha256("|".join(parts).encode()).hexdigest()


def basins_cache_directory(config: SweepConfig, basins: BasinsConfig) -> Path:
    """``<output dir>/.cache/<output stem>-basins-<first 20 hex digits of the key>``."""
    from pipeline.study.sweep import CACHE_FOLDER

    key = basins_cache_key(config, basins)[:20]
    return config.output.parent / CACHE_FOLDER / f"{config.output.stem}-{BASINS_CACHE_INFIX}-{key}"


def chunk_name(start: int, stop: int) -> str:
    """The name of the chunk of runs start..stop - 1."""
    return f"runs-{start:012d}-{stop:012d}"


def _chunk_table(point: np.ndarray, runs: dict, labels: np.ndarray, basins: BasinsConfig, start: int) -> pa.Table:
    columns = {"run": pa.array(np.arange(start, start + point.size, dtype=np.int64)),
               "point": pa.array(np.asarray(point, dtype=np.int64))}  # fmt: skip
    for name in basins.names:
        columns[name] = pa.array(np.asarray(runs[name], dtype=np.float64))
    columns["label"] = pa.array([str(v) for v in labels], type=pa.string())
    return pa.table(columns)


def check_chunk(table: pa.Table, config: SweepConfig, basins: BasinsConfig, start: int, stop: int) -> np.ndarray:
    """The labels of a basins chunk's table if it holds runs start..stop - 1 of this
    study exactly (columns, run and point indices, sampled values, known labels);
    ChunkError (one line) naming the first difference otherwise."""
    from pipeline.study.chunks import ChunkError

    expected = ["run", "point", *basins.names, "label"]
    if table.column_names != expected:
        raise ChunkError(f"columns {table.column_names[:6]} are not {expected}")
    if table.num_rows != stop - start:
        raise ChunkError(f"{table.num_rows} rows, expected {stop - start}")
    if table.column("run").null_count or not np.array_equal(table.column("run").to_numpy(), np.arange(start, stop)):
        raise ChunkError("run indices differ from the chunk's")
    point, runs = run_inputs(config, basins, start, stop)
    for name, want in (("point", point), *((n, runs[n]) for n in basins.names)):
        column = table.column(name)
        if column.null_count or not np.array_equal(column.to_numpy(zero_copy_only=False), want):
            raise ChunkError(f"column {name} differs from the study's draw")
    labels = table.column("label")
    if labels.null_count or not pa.types.is_string(labels.type):
        raise ChunkError("column label is not text without nulls")
    values = np.asarray(labels.to_pylist(), dtype=object)
    unknown = set(values) - set(LABELS)
    if unknown:
        raise ChunkError(f"unknown label {sorted(unknown)[0][:30]!r}")
    return values


@dataclass
class BasinsChunks:
    """The chunk cache of one basins study (``directory`` None: no cache). Counts the
    batches computed and found intact; ``on_chunk(start, stop)`` is called after each
    computed batch is stored (tests interrupt a study with it)."""

    config: SweepConfig
    basins: BasinsConfig
    directory: Path | None
    on_chunk: Any = None
    computed: int = 0
    cached: int = 0
    key: str = ""
    _lock: Any = field(default_factory=threading.Lock, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.directory is not None and not self.key:
            self.key = basins_cache_key(self.config, self.basins)

    def path(self, start: int, stop: int) -> Path:
        from pipeline.study.chunks import CHUNK_SUFFIX

        assert self.directory is not None
        return self.directory / f"{chunk_name(start, stop)}{CHUNK_SUFFIX}"

    def claim(self, start: int, stop: int):
        from pipeline.study.chunks import ChunkClaim

        return ChunkClaim(chunk_name(start, stop), self.key, np.arange(start, stop, dtype=np.int64))

    def cached_counts(self, start: int, stop: int) -> np.ndarray | None:
        """The label counts of batch start..stop from an intact cached chunk, or None
        (no cache, no file, or a damaged one: said on stderr and removed)."""
        import sys

        from pipeline.study.chunks import ChunkError, read_chunk, remove

        if self.directory is None:
            return None
        path = self.path(start, stop)
        if not os.path.lexists(path):
            return None
        try:
            labels = check_chunk(read_chunk(path, self.claim(start, stop)), self.config, self.basins, start, stop)
        except ChunkError as err:
            print(f"pipeline basins: cached chunk {path} is damaged ({' '.join(str(err).split())}); computing it again",
                  file=sys.stderr, flush=True)  # fmt: skip
            remove(path)
            return None
        self.cached += 1
        point = np.arange(start, stop, dtype=np.int64) // self.basins.samples
        return label_counts(labels, point, self.config.n_points)

    def compute(self, start: int, stop: int) -> np.ndarray:
        """Run batch start..stop, store it (with a cache) and return its label counts."""
        from pipeline.study.chunks import write_chunk

        point, runs, labels = _run_labels(self.config, self.basins, start, stop)
        if self.directory is not None:
            write_chunk(self.path(start, stop), _chunk_table(point, runs, labels, self.basins, start),
                        self.claim(start, stop))  # fmt: skip
        with self._lock:  # worker threads count too
            self.computed += 1
        if self.on_chunk is not None:
            self.on_chunk(start, stop)
        return label_counts(labels, point, self.config.n_points)


def basin_columns(
    config: SweepConfig, basins: BasinsConfig, chunks: BasinsChunks | None = None
) -> dict[str, np.ndarray]:
    """Run every grid point's K samples; returns the table's columns: the axes,
    ``point``, ``samples``, ``fraction_L`` and ``stderr_L``. Memory: one batch of
    ``chunk_size`` runs per thread and the counts (n_points x labels integers).
    With ``chunks`` (a cache), batches with an intact cached chunk are not run again
    and each computed batch is stored as soon as it is done."""
    from pipeline.study.budget import check_step_budget
    from pipeline.study.grid import grid_values

    basins.check(config)
    check_step_budget(config)
    chunks = chunks if chunks is not None else BasinsChunks(config, basins, None)
    wanted = (os.cpu_count() or 1) if config.run.n_jobs == -1 else config.run.n_jobs
    batches = run_batches(config.n_points, basins, wanted)
    counts = np.zeros((config.n_points, len(LABELS)), dtype=np.int64)
    pending = []
    for bounds in batches:
        found = chunks.cached_counts(*bounds)
        if found is None:
            pending.append(bounds)
        else:
            counts += found
    n_jobs = min(len(pending), wanted)
    if n_jobs > 1:
        from concurrent.futures import ThreadPoolExecutor

        _load_kernel(config)
        pool = ThreadPoolExecutor(max_workers=n_jobs)
        try:
            for part in pool.map(lambda bounds: chunks.compute(*bounds), pending):
                counts += part
        except BaseException:  # Ctrl-C: batches not started are dropped, finished ones are kept
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown()
    else:
        for start, stop in pending:
            counts += chunks.compute(start, stop)
    done = counts.sum(axis=1)
    if not np.all(done == basins.samples):
        bad = int(np.nonzero(done != basins.samples)[0][0])
        raise RuntimeError(f"grid point {bad} has {int(done[bad])} runs, expected {basins.samples} (a bug)")
    point = np.arange(config.n_points, dtype=np.int64)
    values = grid_values(config, points=point)
    columns: dict[str, np.ndarray] = {axis.name: values[axis.name] for axis in config.axes}
    columns["point"] = point
    columns["samples"] = np.full(config.n_points, basins.samples, dtype=np.int64)
    columns.update(fractions(counts, basins.samples))
    return columns


def _load_kernel(config: SweepConfig) -> None:
    """Import the model's generated numba kernel module in this thread before worker
    threads run it (two threads importing it at once saw a half-initialised module)."""
    from pipeline.engines.registry import resolve_engine

    if resolve_engine(config.solver.engine) == "numba":
        from pipeline.engines.numba_engine import kernel_module

        kernel_module(config.model.resolve())


def run_basins(config: SweepConfig, basins: BasinsConfig) -> pd.DataFrame:
    """The basin-stability table of ``config``'s grid (one row per cell, C order):
    the axes, ``point``, ``samples``, and ``fraction_L``, ``stderr_L`` per label."""
    return pd.DataFrame(basin_columns(config, basins))


def basins_metadata(config: SweepConfig, basins: BasinsConfig) -> dict[str, Any]:
    """The config the table came from (the sweep's resolved config plus ``basins``)."""
    return {**config.to_dict(), "basins": basins.to_dict()}


def write_basins(frame: pd.DataFrame, path: str | os.PathLike, config: SweepConfig, basins: BasinsConfig) -> Path:
    """Write the table to Parquet at ``path`` atomically (temporary file, rename), with
    the config (YAML), the package and basins schema versions and the sweep file it
    ran from (``store.SOURCE_KEY``: only that file's runs replace it without --force)
    in the metadata under ``pipeline.study.store.METADATA_KEY``."""
    from pipeline.study.integrity import digest_metadata
    from pipeline.study.store import (
        METADATA_KEY,
        SOURCE_KEY,
        config_source,
        provenance,
        source_record,
        write_atomic_bytes,
    )

    table = pa.Table.from_pandas(frame, preserve_index=False)
    source = config_source(config)
    meta = {
        "schema_version": BASINS_SCHEMA_VERSION,
        "kind": BASINS_KIND,
        "package_version": __version__,
        **provenance(basins_metadata(config, basins)),
        **({SOURCE_KEY: source_record(source, path)} if source is not None else {}),  # its owner (check_output)
        "config": dump_yaml(basins_metadata(config, basins)),
    }
    encoded = json.dumps(meta).encode()
    table = table.replace_schema_metadata(
        {**(table.schema.metadata or {}), METADATA_KEY: encoded, **digest_metadata(table, encoded)}
    )  # the checksum of its values and metadata, as a results file's (``integrity``)
    buffer = io.BytesIO()
    pq.write_table(table, buffer)
    target = Path(path)
    write_atomic_bytes(target, buffer.getvalue(), clean_stale=True)
    return target


def read_basins(path: str | os.PathLike) -> tuple[pd.DataFrame, dict[str, Any]]:
    """A basins table and its config (a dict) from a file ``write_basins`` wrote,
    checked as every reader's (``basins_file.read_basins_table``)."""
    from pipeline.study.basins_file import read_basins_table

    table = read_basins_table(path)
    return table.frame, table.metadata["config"]


@dataclass(frozen=True)
class BasinsOutcome:
    """A finished basins study: its table, where it went, how long it took (s), and
    how many batches were computed and how many came intact from the chunk cache."""

    frame: pd.DataFrame
    path: Path | None
    seconds: float
    runs: int
    computed_chunks: int = 0
    cached_chunks: int = 0


def basins_study(
    config: SweepConfig,
    basins: BasinsConfig,
    out: str | os.PathLike | None = None,
    write: bool = True,
    *,
    cache: bool = True,
    fresh: bool = False,
    on_chunk=None,
    lock_timeout: float | None = None,
) -> BasinsOutcome:
    """Run and (``write``) store the study at ``out`` (default ``config.output``).

    With ``write`` and ``cache`` (the default) finished batches are kept in the chunk
    cache beside the output (``basins_cache_directory``), so a rerun after an
    interruption computes only the batches not yet stored; ``fresh`` drops them first.
    One run at a time holds a cache (``sweep.cache_lock``; ``lock_timeout`` s, None:
    wait). ``on_chunk(start, stop)`` is called after each computed batch is stored."""
    from dataclasses import replace

    from pipeline.study.chunks import CHUNK_SUFFIX, remove
    from pipeline.study.store import OutputPathError
    from pipeline.study.sweep import cache_lock

    start = time.perf_counter()
    target = Path(out) if out is not None else config.output
    if not (write and cache):
        chunks = BasinsChunks(config, basins, None, on_chunk)
        frame = pd.DataFrame(basin_columns(config, basins, chunks))
        path = write_basins(frame, target, config, basins) if write else None
    else:
        located = replace(config, output=target)
        directory = basins_cache_directory(located, basins)
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OutputPathError(f"{target}: cannot make its chunk cache {directory} ({err.strerror})") from None
        with cache_lock(directory, lock_timeout):
            if fresh:
                for stale in directory.glob(f"*{CHUNK_SUFFIX}"):
                    remove(stale)
            chunks = BasinsChunks(located, basins, directory, on_chunk)
            frame = pd.DataFrame(basin_columns(located, basins, chunks))
            path = write_basins(frame, target, config, basins)
    return BasinsOutcome(frame, path, time.perf_counter() - start, config.n_points * basins.samples,
                         chunks.computed, chunks.cached)  # fmt: skip


__all__ = [
    "BASINS_KEYS",
    "BasinsChunks",
    "basins_cache_directory",
    "basins_cache_key",
    "check_chunk",
    "BasinsConfig",
    "BasinsOutcome",
    "basin_columns",
    "fractions",
    "label_counts",
    "run_batches",
    "run_inputs",
    "basin_inputs",
    "basins_study",
    "fraction_columns",
    "load_basins",
    "read_basins",
    "run_basins",
    "sample_initial",
    "standard_error",
    "write_basins",
]
