"""The results table: schema, Parquet writing (atomic) and reading.

One row per grid point. The schema follows the model (``columns_for(model)``): the
grid point, every parameter and initial value of the model, the variant, the label,
one amplitude per coordinate (amplitude_q1..amplitude_qN), the other features, the
step and the linear columns. Every column's unit and description are also written
into the Parquet field metadata (keys ``unit`` and ``description``). The file's
key-value metadata carries the resolved config as YAML (its ``model`` section names
the model: ``results_model(config)`` gives it back), the package version and the
schema version, so a results file explains itself; ``pd.read_parquet(path)`` alone
gives the tidy frame.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import yaml

from pipeline import __version__
from pipeline.classification.classify import LABELS
from pipeline.models import DEFAULT_MODEL, VARIANTS, Model

if TYPE_CHECKING:  # pandas is imported by pyarrow when a frame is made, not here:
    import pandas as pd  # sweep workers only write Arrow chunks and never pay for it

SCHEMA_VERSION = 3  # 2: decay_time; 3: the schema follows the model (any N), units in field metadata
METADATA_KEY = b"pipeline"
LINEAR_LABELS: tuple[str, ...] = ("stable", "flutter", "neutral", "divergence")
MODEL_NAMES: tuple[str, ...] = VARIANTS  # the ``model`` column holds the variant

#: A column: (dtype, unit, description).
Column = tuple[str, str, str]


def columns_for(model: Model | None = None) -> dict[str, Column]:
    """Every column of ``model``'s results table (default: the default model), its
    dtype, unit and description, in table order (the README renders this)."""
    return dict(_columns_for(model))


@cache
def _columns_for(model: Model | None) -> dict[str, Column]:
    if model is None:
        from pipeline.study.config import ModelChoice

        model = ModelChoice().resolve()
    coordinates = model.coordinate_names
    largest = f"max({', '.join(f'|{q}|' for q in coordinates)})" if len(coordinates) <= 2 else "max_i |q_i|"
    columns: dict[str, Column] = {"point": ("int64", "", "index of the grid point in grid order")}
    for spec in model.parameters:
        columns[spec.name] = ("float64", spec.unit, f"model parameter: {spec.description}")
    for name in model.initial_names:
        state = name[:-2]
        unit, what = ("rad", "angle") if state.startswith("q") else ("rad/s", "angular rate")
        columns[name] = ("float64", unit, f"initial value of {state} (link {state[1:]} {what})")
    columns["model"] = ("category", "", f"variant of model {model.key.rsplit('-', 1)[0]}: cubic (third-order "
                        "truncation, the paper's eq. 13 for ziegler) or exact")  # fmt: skip
    columns["label"] = ("category", "", "simulated outcome: " + ", ".join(LABELS))
    for q in coordinates:
        columns[f"amplitude_{q}"] = ("float64", "rad", f"max |{q}| over the last 10 % of the run")
    columns.update(
        {
            "growth_rate": ("float64", "1/s", "envelope growth rate fitted over the settled part (NaN if too short)"),
            "period": ("float64", "s", "mean period of q1 from upward zero crossings (settled part)"),
            "escape_time": (
                "float64",
                "s",
                "time the run left the escape radius or went non-finite (NaN if never)",
            ),
            "decay_time": (
                "float64",
                "s",
                "time the run was stopped as decayed, its envelope below decay_ratio x its start (NaN if it ran on)",
            ),
            "initial_amplitude": ("float64", "rad", f"{largest} in the first envelope window"),
            "settled_amplitude": ("float64", "rad", f"{largest} in the last envelope group"),
            "envelope_spread": ("float64", "", "(max - min) / max of the settled envelope groups"),
            "envelope_groups": ("int64", "", "envelope groups the growth rate was fitted on"),
            "settled_duration": ("float64", "s", "time spanned by those groups"),
            "crossings": ("int64", "", "upward zero crossings of q1 in the settled part"),
            "t_end_used": ("float64", "s", "duration finally integrated (t_end, doubled up to t_max if undecided)"),
            "dt": ("float64", "s", "time step"),
            "linear_abscissa": ("float64", "1/s", "spectral abscissa of the linearisation at q = 0"),
            "linear_label": ("category", "", " / ".join(LINEAR_LABELS) + " from the eigenvalues"),
            "inferred": ("bool", "", "True where adaptive refinement filled the cell from agreeing corners"),
        }
    )
    return columns


#: The columns of the default model (ziegler: two coordinates).
COLUMNS: dict[str, Column] = columns_for()

CATEGORIES: dict[str, tuple[str, ...]] = {
    "label": LABELS,
    "linear_label": LINEAR_LABELS,
    "model": MODEL_NAMES,
}


def results_model(config: Mapping | None) -> Model:
    """The model a results file was computed with, from its config dict (the
    ``model`` section; the legacy ``solver.model`` as the variant; defaults as in
    ``pipeline.study.config``)."""
    from pipeline.study.config import ModelChoice

    config = config or {}
    section = config.get("model") or {}
    solver = config.get("solver") or {}
    variant = section.get("variant") or solver.get("model") or "cubic"
    return ModelChoice(section.get("name") or DEFAULT_MODEL, variant, section.get("n_links")).resolve()


def _field_metadata(column: Column) -> dict[bytes, bytes]:
    _, unit, description = column
    return {b"unit": unit.encode(), b"description": description.encode()}


def _typed_array(name: str, dtype: str, values) -> pa.Array:
    """One column as an Arrow array of its schema type (categories as dictionaries
    over the fixed category list, so that every chunk shares one dictionary)."""
    if dtype == "category":
        categories = CATEGORIES[name]
        code_of = {value: code for code, value in enumerate(categories)}
        values = np.asarray(values, dtype=object).tolist()
        codes = np.fromiter((code_of.get(value, -1) for value in values), dtype=np.int8, count=len(values))
        if np.any(codes < 0):
            unknown = sorted({str(value) for value in values if value not in code_of})
            raise ValueError(f"column {name} has {unknown}; allowed: {categories}")
        return pa.DictionaryArray.from_arrays(pa.array(codes, pa.int8()), pa.array(list(categories)))
    return pa.array(np.asarray(values).astype(dtype))


def to_table(columns: Mapping[str, np.ndarray], model: Model | None = None) -> pa.Table:
    """The typed results table of ``model`` (default: the default model) from column
    arrays (every key of ``columns_for(model)``), units in the field metadata."""
    schema = columns_for(model)
    missing = [name for name in schema if name not in columns]
    if missing:
        raise KeyError(f"results lack columns {missing}")
    arrays = [_typed_array(name, column[0], columns[name]) for name, column in schema.items()]
    fields = [
        pa.field(name, array.type, metadata=_field_metadata(column))
        for (name, column), array in zip(schema.items(), arrays, strict=True)
    ]
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


def frame_from_tables(tables: list[pa.Table], model: Model | None = None) -> pd.DataFrame:
    """One DataFrame from tables of the results schema, in order."""
    if not tables:
        return to_frame({name: [] for name in columns_for(model)}, model)
    return pa.concat_tables(tables).to_pandas()


def to_frame(columns: Mapping[str, np.ndarray], model: Model | None = None) -> pd.DataFrame:
    """The typed results DataFrame from column arrays (every key of ``columns_for(model)``)."""
    return to_table(columns, model).to_pandas()


#: Suffix of the cached chunks: Arrow IPC files, which write and read about ten
#: times faster than Parquet at chunk size (the final results are Parquet).
CHUNK_SUFFIX = ".arrow"


def write_chunk(path: Path, columns: Mapping[str, np.ndarray], model: Model | None = None) -> None:
    """Store one chunk's columns at ``path`` atomically (temporary name, rename)."""
    table = to_table(columns, model)
    tmp = atomic_path(path)
    try:
        with pa.OSFile(str(tmp), "wb") as sink, pa.ipc.new_file(sink, table.schema) as writer:
            writer.write_table(table)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def read_chunks(paths: list[Path], model: Model | None = None) -> pd.DataFrame:
    """The rows of the chunk files ``paths``, in order, as one DataFrame."""
    tables = []
    for path in paths:
        with pa.memory_map(str(path), "r") as source:
            tables.append(pa.ipc.open_file(source).read_all())
    return frame_from_tables(tables, model)


def atomic_path(path: Path) -> Path:
    """A temporary sibling of ``path`` that is renamed into place when complete."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(handle)
    # mkstemp makes the file owner-only; results are ordinary files (umask applies).
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(name, 0o666 & ~umask)
    return Path(name)


def write_atomic_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    tmp = atomic_path(path)
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_results(frame: pd.DataFrame, path: str | os.PathLike, config: dict) -> Path:
    """Write ``frame`` to Parquet at ``path`` atomically, with the config (a plain
    dict, stored as YAML), package version and schema version in the metadata and
    each known column's unit and description in its field metadata."""
    path = Path(path)
    table = pa.Table.from_pandas(frame, preserve_index=False)
    schema = columns_for(results_model(config))
    fields = [f.with_metadata(_field_metadata(schema[f.name])) if f.name in schema else f for f in table.schema]
    table = pa.Table.from_arrays(table.columns, schema=pa.schema(fields, metadata=table.schema.metadata))
    meta = dict(table.schema.metadata or {})
    meta[METADATA_KEY] = json.dumps(
        {
            "schema_version": SCHEMA_VERSION,
            "package_version": __version__,
            "config": yaml.safe_dump(config, sort_keys=False),
        }
    ).encode()
    table = table.replace_schema_metadata(meta)
    tmp = atomic_path(path)
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


class ResultsError(ValueError):
    """A file that is not a readable results table of this pipeline; ``str()`` is one
    line naming the file and what is wrong with it."""


def _one_line(error: BaseException) -> str:
    return " ".join(f"{type(error).__name__}: {error}".split())[:200]


def read_metadata(path: str | os.PathLike) -> dict:
    """The pipeline metadata of a results file: schema_version, package_version and
    config (parsed back into a dict). Raises ResultsError for anything else."""
    try:
        meta = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowException) as err:
        raise ResultsError(f"{path}: not a readable Parquet file ({_one_line(err)})") from None
    if METADATA_KEY not in meta:
        raise ResultsError(f"{path}: not a pipeline results file (no '{METADATA_KEY.decode()}' metadata)")
    try:
        info = json.loads(meta[METADATA_KEY])
        info["config"] = yaml.safe_load(info["config"])
        if not isinstance(info["config"], dict) or not isinstance(info.get("schema_version"), int):
            raise TypeError("config or schema_version of the wrong type")
    except (ValueError, TypeError, KeyError, yaml.YAMLError) as err:
        raise ResultsError(
            f"{path}: damaged pipeline metadata ({_one_line(err)}); a trajectory file of "
            "`simulate` is not a results table"
        ) from None
    return info


def read_results(path: str | os.PathLike) -> tuple[pd.DataFrame, dict]:
    """The results DataFrame and the config dict it was computed from
    (``results_model(config)`` gives the model). Raises ResultsError (one line) for
    a file that is not a complete results table of this pipeline."""
    info = read_metadata(path)
    if info["schema_version"] != SCHEMA_VERSION:
        raise ResultsError(f"{path}: schema version {info['schema_version']}, this pipeline reads {SCHEMA_VERSION}")
    try:
        frame = pq.read_table(path).to_pandas()
    except (OSError, pa.ArrowException) as err:
        raise ResultsError(f"{path}: not a readable Parquet file ({_one_line(err)})") from None
    try:
        model = results_model(info["config"])
    except (TypeError, ValueError, AttributeError, KeyError) as err:
        raise ResultsError(f"{path}: its config names no known model ({_one_line(err)})") from None
    missing = [name for name in columns_for(model) if name not in frame.columns]
    if missing:
        raise ResultsError(f"{path}: lacks the columns {missing} of model {model.key}")
    if frame.empty:
        raise ResultsError(f"{path}: holds no rows")
    return frame, info["config"]


class OutputPathError(ValueError):
    """An output path that must not be written; ``str()`` is one line."""


def _is_results_file(path: Path) -> bool:
    try:
        read_metadata(path)
        return True
    except ResultsError:
        return False


def _is_json_file(path: Path) -> bool:
    try:
        json.loads(path.read_text())
        return True
    except (OSError, ValueError):
        return False


#: What may be replaced at an output path without --force, by kind of output.
REPLACEABLE = {"results": (".parquet", _is_results_file), "metrics": (".json", _is_json_file)}


def _check_writable(path: str | os.PathLike, folder: Path) -> None:
    """``folder`` (resolved) can be made and written: its nearest existing ancestor is
    a writable directory. Refused with OutputPathError naming ``path``."""
    ancestor = folder
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputPathError(f"{path}: its folder {ancestor} is a file")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputPathError(f"{path}: cannot write in {ancestor}")


def check_folder(path: str | os.PathLike) -> Path:
    """Check an output folder before any work; returns it resolved. Refused
    (OutputPathError, one line): an existing file, an ancestor that is a file, or a
    place that cannot be written."""
    target = Path(path).expanduser().resolve()
    if target.exists() and not target.is_dir():
        raise OutputPathError(f"{path}: is a file; give a folder")
    _check_writable(path, target)
    return target


def check_output(path: str | os.PathLike, kind: str, *, force: bool = False, inputs: tuple = ()) -> Path:
    """Check an output path before any work is done; returns it resolved.

    Refused (OutputPathError, one line): a directory; a parent that is a file or
    cannot be created or written; one of the command's ``inputs``; a name without
    the kind's suffix (.parquet for results, .json for metrics); and, unless
    ``force``, an existing file that is not an earlier output of the same kind (a
    results table, a JSON file), so that no other file is ever overwritten.
    """
    suffix, same_kind = REPLACEABLE[kind]
    target = Path(path).expanduser().resolve()
    if target.suffix != suffix:
        raise OutputPathError(f"{path}: a {kind} file must end in {suffix}")
    if target.is_dir():
        raise OutputPathError(f"{path}: is a directory; give a file name ending in {suffix}")
    if any(target == Path(other).expanduser().resolve() for other in inputs):
        raise OutputPathError(f"{path}: is an input of this command; choose another output")
    _check_writable(path, target.parent)
    if target.exists() and not force and not same_kind(target):
        raise OutputPathError(
            f"{path}: exists and is not an earlier {kind} file of this pipeline; not replaced (--force replaces it)"
        )
    return target
