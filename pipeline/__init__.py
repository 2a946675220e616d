"""pipeline: parameter-sweep stability maps of follower-force columns.

The two-bar follower-force column of ``shared/model.md`` (Ziegler's pendulum, the
discrete Beck column) is integrated in vectorised batches with classical RK4, each run
is classified from its measured dynamics, and the results are stored as Parquet and
drawn beside the linear flutter boundary.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("pipeline")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
