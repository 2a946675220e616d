"""The results table: schema, Parquet writing (atomic) and reading.

One row per grid point. The file's key-value metadata carries the resolved config
as YAML, the package version and the schema version, so a results file explains
itself; ``pd.read_parquet(path)`` alone gives the tidy frame.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import yaml

from pipeline import __version__
from pipeline.classification.classify import LABELS
from pipeline.models.legacy import INITIAL_NAMES, PARAMETER_NAMES

if TYPE_CHECKING:  # pandas is imported by pyarrow when a frame is made, not here:
    import pandas as pd  # sweep workers only write Arrow chunks and never pay for it

SCHEMA_VERSION = 2  # 2: decay_time
METADATA_KEY = b"pipeline"
LINEAR_LABELS: tuple[str, ...] = ("stable", "flutter", "neutral")
MODEL_NAMES: tuple[str, ...] = ("cubic", "exact")

#: Every column, its dtype and unit, in table order (the README renders this).
COLUMNS: dict[str, tuple[str, str, str]] = {
    "point": ("int64", "", "index of the grid point in grid order"),
    **{
        name: ("float64", unit, "model parameter")
        for name, unit in zip(PARAMETER_NAMES, ("", "1/s", "1/s^2", "", "", "1/s^2"), strict=True)
    },
    **{
        name: ("float64", unit, "initial value")
        for name, unit in zip(INITIAL_NAMES, ("rad", "rad", "rad/s", "rad/s"), strict=True)
    },
    "model": ("category", "", "cubic (paper's eq. 13) or exact"),
    "label": ("category", "", "simulated outcome: " + ", ".join(LABELS)),
    "amplitude_q1": ("float64", "rad", "max |q1| over the last 10 % of the run"),
    "amplitude_q2": ("float64", "rad", "max |q2| over the last 10 % of the run"),
    "growth_rate": ("float64", "1/s", "envelope growth rate fitted over the settled part (NaN if too short)"),
    "period": ("float64", "s", "mean period of q1 from upward zero crossings (settled part)"),
    "escape_time": ("float64", "s", "time the run left the escape radius or went non-finite (NaN if never)"),
    "decay_time": (
        "float64",
        "s",
        "time the run was stopped as decayed, its envelope below decay_ratio x its start (NaN if it ran on)",
    ),
    "initial_amplitude": ("float64", "rad", "max(|q1|, |q2|) in the first envelope window"),
    "settled_amplitude": ("float64", "rad", "max(|q1|, |q2|) in the last envelope group"),
    "envelope_spread": ("float64", "", "(max - min) / max of the settled envelope groups"),
    "envelope_groups": ("int64", "", "envelope groups the growth rate was fitted on"),
    "settled_duration": ("float64", "s", "time spanned by those groups"),
    "crossings": ("int64", "", "upward zero crossings of q1 in the settled part"),
    "t_end_used": ("float64", "s", "duration finally integrated (t_end, doubled up to t_max if undecided)"),
    "dt": ("float64", "s", "time step"),
    "linear_abscissa": ("float64", "1/s", "spectral abscissa of the linearisation at q = 0"),
    "linear_label": ("category", "", "stable / flutter / neutral from the eigenvalues"),
    "inferred": ("bool", "", "True where adaptive refinement filled the cell from agreeing corners"),
}

CATEGORIES: dict[str, tuple[str, ...]] = {
    "label": LABELS,
    "linear_label": LINEAR_LABELS,
    "model": MODEL_NAMES,
}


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


def to_table(columns: dict[str, np.ndarray]) -> pa.Table:
    """The typed results table from column arrays (every key of COLUMNS)."""
    missing = [name for name in COLUMNS if name not in columns]
    if missing:
        raise KeyError(f"results lack columns {missing}")
    return pa.table({name: _typed_array(name, dtype, columns[name]) for name, (dtype, _, _) in COLUMNS.items()})


def frame_from_tables(tables: list[pa.Table]) -> pd.DataFrame:
    """One DataFrame from tables of the results schema, in order."""
    if not tables:
        return to_frame({name: [] for name in COLUMNS})
    return pa.concat_tables(tables).to_pandas()


def to_frame(columns: dict[str, np.ndarray]) -> pd.DataFrame:
    """The typed results DataFrame from column arrays (every key of COLUMNS)."""
    return to_table(columns).to_pandas()


#: Suffix of the cached chunks: Arrow IPC files, which write and read about ten
#: times faster than Parquet at chunk size (the final results are Parquet).
CHUNK_SUFFIX = ".arrow"


def write_chunk(path: Path, columns: dict[str, np.ndarray]) -> None:
    """Store one chunk's columns at ``path`` atomically (temporary name, rename)."""
    table = to_table(columns)
    tmp = atomic_path(path)
    try:
        with pa.OSFile(str(tmp), "wb") as sink, pa.ipc.new_file(sink, table.schema) as writer:
            writer.write_table(table)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def read_chunks(paths: list[Path]) -> pd.DataFrame:
    """The rows of the chunk files ``paths``, in order, as one DataFrame."""
    tables = []
    for path in paths:
        with pa.memory_map(str(path), "r") as source:
            tables.append(pa.ipc.open_file(source).read_all())
    return frame_from_tables(tables)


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
    dict, stored as YAML), package version and schema version in the metadata."""
    path = Path(path)
    table = pa.Table.from_pandas(frame, preserve_index=False)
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


def read_metadata(path: str | os.PathLike) -> dict:
    """The pipeline metadata of a results file: schema_version, package_version and
    config (parsed back into a dict)."""
    meta = pq.read_schema(path).metadata or {}
    if METADATA_KEY not in meta:
        raise ValueError(f"{path}: not a pipeline results file (no '{METADATA_KEY.decode()}' metadata)")
    info = json.loads(meta[METADATA_KEY])
    info["config"] = yaml.safe_load(info["config"])
    return info


def read_results(path: str | os.PathLike) -> tuple[pd.DataFrame, dict]:
    """The results DataFrame and the config dict it was computed from."""
    info = read_metadata(path)
    if info["schema_version"] != SCHEMA_VERSION:
        raise ValueError(f"{path}: schema version {info['schema_version']}, this pipeline reads {SCHEMA_VERSION}")
    return pq.read_table(path).to_pandas(), info["config"]
