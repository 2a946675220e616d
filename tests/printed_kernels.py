"""Test helper: a model's numpy kernel printed afresh (not through the shared cache)
under other printer switches, and its accelerations."""

from __future__ import annotations

import numpy as np

from pipeline.models import codegen


def printed_accelerations(model, params, y, **switches) -> tuple[np.ndarray, str]:
    """The accelerations at the states ``y`` (rows) of ``model``'s numpy kernel printed
    with ``codegen`` switches set as given (e.g. STRUCTURED_SOLVE_MIN=None), and the
    printed source."""
    saved = {name: getattr(codegen, name) for name in switches}
    for name, value in switches.items():
        setattr(codegen, name, value)
    try:
        source = codegen.numpy_kernel_module(model.equations)
    finally:
        for name, value in saved.items():
            setattr(codegen, name, value)
    namespace: dict = {}
    exec(compile(source, f"<{model.key} {switches}>", "exec"), namespace)
    konst = namespace["constants"](params.arrays(model.parameter_names))
    return np.array(namespace["accelerations"](list(y), konst)), source
