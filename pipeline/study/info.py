"""What a results file holds and how it was made (``python -m pipeline info``).

Read from the file alone: its pipeline metadata (the resolved config, the package
and schema versions, the engine "auto" resolved to and the UTC time the table was
computed; files written before these were recorded say "not recorded") and its
table (rows, label counts), plus the file's size and modification time. The rows
are checked against the stored config first (``store.read_results(grid=True)``).
A basins table (``pipeline basins``) is described too (``basins_file.basins_info``):
its config, cells, samples and the label counts over all its runs.
"""

from __future__ import annotations

import os
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

#: Metadata keys (besides config, schema_version and package_version) that describe
#: how the table was computed, shown when a writer stored them.
PROVENANCE_KEYS: tuple[str, ...] = ("engine", "computed_at", "created", "written_at", "host", "seconds", "code_digest")
#: Shown for provenance an older writer did not record.
NOT_RECORDED = "not recorded"


def results_info(path: str | os.PathLike) -> dict[str, Any]:
    """A JSON-able description of the results file at ``path``. Raises
    ``store.ResultsError`` (one line) for a file that is not a results table."""
    from pipeline.study.config import config_from_dict
    from pipeline.study.store import is_basins_table, read_metadata, read_results

    path = Path(path)
    metadata = read_metadata(path)
    if is_basins_table(metadata):
        from pipeline.study.basins_file import basins_info, read_basins_table

        return basins_info(read_basins_table(path))
    frame, raw = read_results(path, grid=True)
    config = config_from_dict(raw, source=str(path))
    model = config.model.resolve()
    counts = frame["label"].value_counts(sort=False)
    stat = path.stat()
    axes = {
        axis.name: {
            "num": axis.num,
            "first": axis.values[0],
            "last": axis.values[-1],
            "scale": axis.scale,
        }
        for axis in config.axes
    }
    return {
        "path": str(path),
        "study": config.study,
        "description": config.description,
        "model": model.key,
        "axes": axes,
        "shape": list(config.shape),
        "points": config.n_points,
        "rows": len(frame),
        "inferred_rows": int(frame["inferred"].sum()) if "inferred" in frame else 0,
        "fixed": dict(config.fixed),
        "along": config.along.to_dict() if config.along is not None else None,
        "labels": {str(label): int(count) for label, count in counts.items()},
        "file_bytes": stat.st_size,
        "file_modified": datetime.fromtimestamp(stat.st_mtime, UTC).isoformat(timespec="seconds"),
        "package_version": metadata.get("package_version"),
        "schema_version": metadata.get("schema_version"),
        "engine": metadata.get("engine"),
        "engine_asked": raw.get("solver", {}).get("engine"),
        "computed_at": metadata.get("computed_at"),
        "solver": raw.get("solver", {}),
        "classifier": raw.get("classifier", {}),
        "refine": raw.get("refine", {}),
        "run": raw.get("run", {}),
        "provenance": {key: metadata[key] for key in PROVENANCE_KEYS if key in metadata},
        "cache": _cache_of(config, path),
        "checksum": _checksum_of(path),
    }


def _checksum_of(path: Path) -> str:
    """The hash the file's values were checked against on reading ('sha256';
    ``store.read_results`` has verified it, and refuses a file without one)."""
    import json

    from pipeline.study.integrity import DIGEST_KEY
    from pipeline.study.store import footer_metadata

    record = footer_metadata(path).get(DIGEST_KEY)
    return str(json.loads(record)["algorithm"])


def _cache_of(config, path: Path) -> dict[str, Any] | None:
    """The chunk cache this study would use now, beside the file itself (its path,
    whether it exists, its size): a rerun with the current code costs nothing only if
    it exists. None if the sweep's cache layout cannot tell."""
    from dataclasses import replace

    try:
        from pipeline.study.sweep import cache_directory

        directory = cache_directory(replace(config, output=path))
    except (ImportError, AttributeError, ValueError, OSError):
        return None
    files = [f for f in directory.rglob("*") if f.is_file()] if directory.is_dir() else []
    return {"path": str(directory), "exists": directory.is_dir(), "bytes": sum(f.stat().st_size for f in files)}


def _computed(info: dict[str, Any]) -> str:
    """'2026-12-15T05:00:00Z by pipeline 0.3.0 (schema 4), engine numba (solver.engine auto)'."""
    engine = info.get("engine") or f"{NOT_RECORDED} (solver.engine {info.get('engine_asked')})"
    asked = info.get("engine_asked")
    if info.get("engine") and asked and asked != info["engine"]:
        engine += f" (solver.engine {asked})"
    when = info.get("computed_at") or NOT_RECORDED
    return f"{when} by pipeline {info['package_version']} (schema {info['schema_version']}), engine {engine}"


def _checksum_text(algorithm: str) -> str:
    from pipeline.study.integrity import ALGORITHM_NAMES

    return f"{ALGORITHM_NAMES.get(algorithm, algorithm)} of the values, verified"


def info_lines(info: dict[str, Any]) -> list[str]:
    """The description of ``results_info`` as text lines for a terminal."""
    from pipeline.study.cachedir import human_size

    axes = ", ".join(
        f"{name} {a['num']} ({a['first']:g}..{a['last']:g}{', log' if a['scale'] == 'log' else ''})"
        for name, a in info["axes"].items()
    )
    fixed = ", ".join(f"{name} {value:g}" for name, value in info["fixed"].items())
    labels = ", ".join(f"{label} {count}" for label, count in info["labels"].items() if count)
    solver = info["solver"]
    if info.get("kind") == "basins":
        sampled = {name for ranges in info["distribution"].values() for name in ranges}
        fixed = ", ".join(f"{name} {value:g}" for name, value in info["fixed"].items() if name not in sampled)
        distribution = "; ".join(
            f"{kind} " + ", ".join(f"{name} [{a:g}, {b:g}]" for name, (a, b) in ranges.items())
            for kind, ranges in info["distribution"].items()
        )
        return [
            f"{info['path']}: basins table of study {info['study']!r}, model {info['model']}",
            *([f"  description  {info['description']}"] if info["description"] else []),
            f"  axes         {axes}",
            f"  fixed        {fixed}",
            f"  cells        {info['rows']} ({' x '.join(map(str, info['shape']))} grid), {info['samples']} samples "
            f"each = {info['runs']} runs",
            f"  sampled      {distribution}, seed {info['seed']}",
            f"  labels       {labels} (runs)",
            f"  file         {human_size(info['file_bytes'])}, modified {info['file_modified']}",
            f"  computed     {_computed(info)}",
            "  solver       " + ", ".join(f"{key} {value}" for key, value in solver.items()),
        ]
    lines = [
        f"{info['path']}: study {info['study']!r}, model {info['model']}",
    ]
    if info["description"]:
        lines.append(f"  description  {info['description']}")
    rows = f"{info['rows']} rows ({' x '.join(map(str, info['shape']))} grid"
    rows += f", {info['inferred_rows']} inferred by refinement)" if info["inferred_rows"] else ")"
    along = info.get("along")
    starts = []
    if along:  # initial.along: the starts are amplitude x direction, not the fixed q_i_0
        starts = ["  initial      along " + ", ".join(f"{key} {value}" for key, value in along.items())]
    lines += [
        f"  axes         {axes}",
        f"  fixed        {fixed}",
        *starts,
        f"  rows         {rows}",
        f"  labels       {labels}",
        f"  file         {human_size(info['file_bytes'])}, modified {info['file_modified']}",
        f"  computed     {_computed(info)}",
        f"  checksum     {_checksum_text(info.get('checksum'))}",
        "  solver       " + ", ".join(f"{key} {value}" for key, value in solver.items()),
    ]
    if info["refine"].get("levels"):
        lines.append(f"  refine       {info['refine']['levels']} levels")
    cache = info.get("cache")
    if cache is not None:
        state = f"{human_size(cache['bytes'])}" if cache["exists"] else "none for the current code (a rerun computes)"
        lines.append(f"  chunk cache  {cache['path']}: {state}")
    for key, value in info["provenance"].items():
        if key not in ("engine", "computed_at"):
            lines.append(f"  {key:12} {value}")
    return lines
