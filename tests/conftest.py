"""Shared fixtures: small configs and a reference integrator (scipy DOP853)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pipeline.models import Model, Parameters, get_model

DOP853_TOLERANCE = {"rtol": 1e-11, "atol": 1e-13}


def dop853(model: str | Model, params: Parameters, y0, t_end: float, t_eval=None):
    """The reference solution of one trajectory by scipy's DOP853 at tight tolerance
    (``model``: a Model, or a variant name of the two-bar column)."""
    model = get_model("ziegler", model) if isinstance(model, str) else model

    def rhs(_t, y):
        return model.derivative(params, y.reshape(-1, 1)).ravel()

    return solve_ivp(
        rhs,
        (0.0, t_end),
        np.asarray(y0, float),
        method="DOP853",
        t_eval=t_eval,
        dense_output=t_eval is None,
        **DOP853_TOLERANCE,
    )


@pytest.fixture
def smoke_dict(tmp_path):
    """A tiny sweep as a plain mapping, writing under tmp_path."""
    return {
        "study": "tiny",
        "grid": {"lam": {"values": [1.0, 4.0, 15.0]}, "mu": {"values": [0.1, 2.0]}},
        "solver": {"t_end": 200, "engine": "numpy"},
        "run": {"chunk_size": 2, "n_jobs": 1, "backend": "sequential"},
        "output": str(tmp_path / "tiny.parquet"),
    }
