"""Which existing files the figure and trajectory outputs of ``plot``, ``simulate`` and
``basins --figure`` may replace without ``--force``: the rule ``store.check_output``
applies to results and metrics files (an earlier output of the same kind may be
replaced, any other file only with ``--force``), for the kinds it does not know.

"Ours" is judged from the file's own bytes, never from its name: a figure is ours
when it is a PNG, SVG or PDF of the kind its suffix says whose creator entry is this
package's (``report.plots.FIGURE_CREATOR``, written by every figure it saves; a
figure of one's own made with matplotlib is not ours, nor one of an older version of
this package, which wrote matplotlib's); a trajectory is ours when it is a Parquet
file with the ``pipeline`` metadata entry that ``simulate`` writes."""

from __future__ import annotations

import json
import os
from pathlib import Path

from pipeline.study.store import OutputPathError, check_folder

#: Figure formats the commands write, by suffix: the bytes such a file starts with.
FIGURE_MAGIC: dict[str, tuple[bytes, ...]] = {
    ".png": (b"\x89PNG\r\n\x1a\n",),
    ".svg": (b"<?xml", b"<svg"),
    ".pdf": (b"%PDF-",),
}
#: Bytes read from each end of a figure to find its creator entry (PNG and SVG carry
#: it in their first kilobyte, a PDF in its info dictionary near the end).
SIGNATURE_BYTES = 8192
#: The Parquet metadata key of simulate's trajectory files (``single._trajectory_parquet``).
TRAJECTORY_KEY = b"pipeline"


def is_our_figure(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a figure of the format its suffix names, saved by this package."""
    from pipeline.report.plots import FIGURE_CREATOR

    target = Path(path)
    magic = FIGURE_MAGIC.get(target.suffix.lower())
    if magic is None:
        return False
    try:
        with open(target, "rb") as handle:
            head = handle.read(SIGNATURE_BYTES)
            size = os.fstat(handle.fileno()).st_size
            handle.seek(max(size - SIGNATURE_BYTES, 0))
            tail = handle.read(SIGNATURE_BYTES)
    except OSError:
        return False
    if not head.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(magic):
        return False
    signature = FIGURE_CREATOR.encode()
    return signature in head or signature in tail


def is_our_trajectory(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a trajectory Parquet file written by ``simulate`` (its
    ``pipeline`` metadata is JSON holding the point's ``summary``)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        meta = pq.read_schema(path).metadata or {}
        info = json.loads(meta[TRAJECTORY_KEY])
    except (OSError, pa.ArrowException, KeyError, ValueError, TypeError):
        return False
    return isinstance(info, dict) and isinstance(info.get("summary"), dict)


#: The judge of each kind of output, and what its message calls an earlier one.
KINDS = {"figure": (is_our_figure, "figure"), "trajectory": (is_our_trajectory, "simulate trajectory")}


def check_replaceable(path: str | os.PathLike, kind: str, *, force: bool = False) -> Path:
    """Check a figure or trajectory output path before any work; returns it resolved.
    Refused (OutputPathError, one line naming ``path``): a directory, a folder that is
    a file or cannot be written (a missing one may be made, as for every output),
    and, unless ``force``, an existing file that is not an earlier output of ``kind``."""
    judge, what = KINDS[kind]
    target = Path(path).expanduser().resolve()
    if target.is_dir():
        raise OutputPathError(f"{path}: is a directory; give a file name")
    check_folder(target.parent)
    if target.exists() and not force and not judge(target):
        raise OutputPathError(
            f"{path}: exists and is not an earlier {what} of this pipeline; not replaced (--force replaces it)"
        )
    return target
