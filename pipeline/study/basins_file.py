"""Checked reading of a basins table (``pipeline basins``, written by
``pipeline.study.basins.write_basins``) for ``info``, ``plot`` and ``export``.

A basins file is recognised by its pipeline metadata (``kind: basins``; the
``schema_version`` is the basins layout's, ``basins.BASINS_SCHEMA_VERSION``). Its
rows are checked against its stored config before anything uses them, as
``store.check_grid`` checks a sweep's: one row per grid cell, the point indices and
the axis values of the grid, ``samples`` the config's K, and per label L of
``classify.LABELS`` a ``fraction_L`` in [0, 1] that is a whole number of samples /
K, the fractions of a cell summing to 1, and ``stderr_L`` the binomial
sqrt(f (1 - f) / K). The footer holds the checksum of the values and the metadata
(``integrity``, as a results file's), recomputed here: a file whose values or config
changed since it was written is refused (version 1, which had none, too). Any
failure is one line (``store.ResultsError``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.classification.classify import LABELS

if TYPE_CHECKING:
    import pandas as pd

    from pipeline.study.basins import BasinsConfig
    from pipeline.study.config import SweepConfig

#: Tolerance of a stored fraction against a whole number of samples / K, of the
#: fractions' sum against 1 and of a standard error against its formula.
FRACTION_TOL = 1e-9


@dataclass(frozen=True)
class BasinsTable:
    """A checked basins table: its ``frame`` (one row per cell), the sweep ``config``
    and the ``basins`` settings it was computed with, and the file's ``metadata``
    (``store.read_metadata``: schema and package version, provenance)."""

    path: Path
    frame: pd.DataFrame
    config: SweepConfig
    basins: BasinsConfig
    metadata: dict[str, Any]

    def label_counts(self) -> dict[str, int]:
        """Runs (cells x samples) that reached each label, over the whole table."""
        k = self.basins.samples
        return {label: int(round(float(self.frame[f"fraction_{label}"].sum()) * k)) for label in LABELS}


#: The basins schema versions this pipeline reads: 2 (version 1 carried no checksum of
#: its values: refused, as results files before schema 5, with "re-run it").
READABLE_BASINS_VERSIONS = (2,)


def read_basins_table(path: str | os.PathLike) -> BasinsTable:
    """The basins table at ``path``, checked (see the module docstring). Raises
    ``store.ResultsError`` (one line) for anything else, a sweep's results table
    included."""
    import pyarrow.parquet as pq

    from pipeline.study.config import ConfigError, config_from_dict
    from pipeline.study.store import (
        _READ_ERRORS,
        ResultsError,
        _one_line,
        footer_metadata,
        is_basins_table,
        read_metadata,
        verify_digest,
    )

    path = Path(path)
    metadata = read_metadata(path)
    if not is_basins_table(metadata):
        raise ResultsError(f"{path}: a sweep's results table, not a basins table")
    if metadata["schema_version"] not in READABLE_BASINS_VERSIONS:
        version = str(metadata["schema_version"])[:20]
        readable = ", ".join(map(str, READABLE_BASINS_VERSIONS))
        raise ResultsError(
            f"{path}: basins schema version {version}, this pipeline reads {readable} (version 1 carries no "
            "checksum of its values); re-run its basins study"
        )
    raw = metadata["config"]
    if not isinstance(raw.get("basins"), dict):
        raise ResultsError(f"{path}: its stored config has no basins section")
    try:
        config = config_from_dict(raw, source=str(path))
    except ConfigError as err:
        raise ResultsError(f"{path}: its stored config is not valid ({err.key}: {err.problem})") from None
    basins = config.basins
    if basins is None:  # a config module without the basins hook
        from pipeline.study.basins import BasinsConfig

        try:
            basins = BasinsConfig.from_mapping(raw["basins"], str(path), config.model.resolve())
        except ConfigError as err:
            raise ResultsError(f"{path}: its stored basins section is not valid ({err.key}: {err.problem})") from None
    try:
        table = pq.read_table(path)
        frame = table.to_pandas()
    except _READ_ERRORS as err:
        raise ResultsError(f"{path}: not a readable Parquet file ({_one_line(err)})") from None
    check_basins_frame(path, frame, config, basins.samples)
    verify_digest(path, table, footer_metadata(path))  # its values and metadata as written
    return BasinsTable(path, frame, config, basins, metadata)


def basins_columns(config: SweepConfig) -> list[str]:
    """The columns of a basins table of ``config``, in the order the writer gives them."""
    columns = [axis.name for axis in config.axes] + ["point", "samples"]
    for label in LABELS:
        columns += [f"fraction_{label}", f"stderr_{label}"]
    return columns


def check_basins_frame(path: str | os.PathLike, frame: pd.DataFrame, config: SweepConfig, samples: int) -> None:
    """The rows of a basins table are the cells of ``config`` with ``samples`` runs
    each (see the module docstring); raises ResultsError (one line)."""
    from pipeline.study.grid import grid_values
    from pipeline.study.store import GRID_ATOL, GRID_RTOL, ResultsError

    missing = [name for name in basins_columns(config) if name not in frame.columns]
    if missing:
        raise ResultsError(f"{path}: lacks the basins columns {missing[:5]}")
    for name in basins_columns(config):
        if getattr(frame[name].dtype, "kind", None) not in "iuf":
            raise ResultsError(f"{path}: column {name} is {frame[name].dtype}, expected numbers")
    where = f"its stored config's grid ({' x '.join(f'{a.name} {a.num}' for a in config.axes)})"
    if len(frame) != config.n_points:
        raise ResultsError(f"{path}: {len(frame)} rows, but {where} has {config.n_points} cells")
    point = frame["point"].to_numpy()
    if not np.array_equal(np.sort(point), np.arange(config.n_points)):
        raise ResultsError(f"{path}: the point column is not the cells 0..{config.n_points - 1} of {where}, once each")
    expected = grid_values(config, points=point)
    for axis in config.axes:
        stored = frame[axis.name].to_numpy(dtype=np.float64)
        bad = np.flatnonzero(~np.isclose(stored, expected[axis.name], rtol=GRID_RTOL, atol=GRID_ATOL))
        if bad.size:
            row = bad[0]
            raise ResultsError(
                f"{path}: row {row} (cell {point[row]}) has {axis.name} = {float(stored[row])!r}, but {where} has "
                f"{float(expected[axis.name][row])!r} there"
            )
    if not np.all(frame["samples"].to_numpy() == samples):
        raise ResultsError(f"{path}: column samples is not the stored basins.samples {samples} in every row")
    fractions = np.column_stack([frame[f"fraction_{label}"].to_numpy(dtype=np.float64) for label in LABELS])
    errors = np.column_stack([frame[f"stderr_{label}"].to_numpy(dtype=np.float64) for label in LABELS])
    counts = fractions * samples
    ok = np.isfinite(fractions) & (fractions >= 0) & (fractions <= 1) & (np.abs(counts - np.round(counts)) <= 1e-6)
    if not ok.all():
        row, column = np.argwhere(~ok)[0]
        raise ResultsError(
            f"{path}: row {row} has fraction_{LABELS[column]} = {float(fractions[row, column])!r}; allowed: a count of "
            f"its {samples} samples / {samples}, in [0, 1]"
        )
    sums = fractions.sum(axis=1)
    bad = np.flatnonzero(np.abs(sums - 1.0) > FRACTION_TOL * len(LABELS))
    if bad.size:
        raise ResultsError(f"{path}: the fractions of row {bad[0]} sum to {float(sums[bad[0]])!r}, not 1")
    formula = np.sqrt(fractions * (1.0 - fractions) / samples)
    bad_error = ~np.isclose(errors, formula, rtol=1e-6, atol=FRACTION_TOL)
    if bad_error.any():
        row, column = np.argwhere(bad_error)[0]
        raise ResultsError(
            f"{path}: row {row} has stderr_{LABELS[column]} = {float(errors[row, column])!r}, not the binomial "
            f"sqrt(f (1 - f) / K) = {float(formula[row, column])!r}"
        )


def basins_info(table: BasinsTable) -> dict[str, Any]:
    """A JSON-able description of a basins table (as ``info.results_info`` is of a
    sweep's): config, cells, samples, label counts over all runs, provenance."""
    from datetime import UTC, datetime

    config, basins, frame = table.config, table.basins, table.frame
    stat = table.path.stat()
    counts = table.label_counts()
    return {
        "path": str(table.path),
        "kind": "basins",
        "study": config.study,
        "description": config.description,
        "model": config.model.resolve().key,
        "axes": {
            a.name: {"num": a.num, "first": a.values[0], "last": a.values[-1], "scale": a.scale} for a in config.axes
        },
        "shape": list(config.shape),
        "points": config.n_points,
        "rows": len(frame),
        "samples": basins.samples,
        "runs": config.n_points * basins.samples,
        "seed": basins.seed,
        "distribution": {basins.distribution: {name: [a, b] for name, a, b in basins.ranges}},
        "fixed": dict(config.fixed),
        "labels": counts,
        "mean_fractions": {label: float(frame[f"fraction_{label}"].mean()) for label in LABELS},
        "file_bytes": stat.st_size,
        "file_modified": datetime.fromtimestamp(stat.st_mtime, UTC).isoformat(timespec="seconds"),
        "package_version": table.metadata.get("package_version"),
        "schema_version": table.metadata.get("schema_version"),
        "engine": table.metadata.get("engine"),
        "computed_at": table.metadata.get("computed_at"),
        "engine_asked": config.solver.engine,
        "solver": table.metadata["config"].get("solver", {}),
    }


def to_xarray(table: BasinsTable):
    """The basins table as an xarray Dataset over its grid axes (coordinates exactly
    the axis values): ``samples`` and every ``fraction_L`` / ``stderr_L`` as
    variables over the grid (units '1', descriptions as attributes), the config as
    the ``config`` attribute."""
    import xarray as xr

    from pipeline import __version__
    from pipeline.study.config import dump_yaml

    config, frame = table.config, table.frame
    dims = tuple(axis.name for axis in config.axes)
    where = np.unravel_index(frame["point"].to_numpy(dtype=np.int64), config.shape)
    data_vars = {}
    for name in ["samples"] + [f"{kind}_{label}" for label in LABELS for kind in ("fraction", "stderr")]:
        values = frame[name].to_numpy()
        grid = np.empty(config.shape, dtype=values.dtype)
        grid[where] = values
        if name == "samples":
            text = "sampled initial states per cell (K)"
        elif name.startswith("fraction_"):
            text = f"fraction of the cell's samples labelled {name[9:]}"
        else:
            text = f"binomial standard error sqrt(f (1 - f) / K) of fraction_{name[7:]}"
        data_vars[name] = (dims, grid, {"long_name": text, "description": text, "units": "1"})
    coords = {axis.name: (axis.name, np.asarray(axis.values, dtype=np.float64)) for axis in config.axes}
    dataset = xr.Dataset(data_vars, coords=coords)
    from pipeline.study.store import columns_for

    schema = columns_for(config.model.resolve())
    for axis in config.axes:
        _, unit, text = schema.get(axis.name, ("", "", axis.name))
        dataset[axis.name].attrs.update({"long_name": text, "description": text, "units": unit or "1"})
        dataset[axis.name].attrs["scale"] = axis.scale
    dataset.attrs.update(
        {
            "Conventions": "CF-1.8",
            "title": config.description or config.study,
            "study": config.study,
            "kind": "basins",
            "model": config.model.resolve().key,
            "source": f"pipeline {__version__}",
            "config": dump_yaml(table.metadata["config"]),
        }
    )
    return dataset
