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


def mpmath_accelerations(model, params, y) -> tuple[np.ndarray, np.ndarray]:
    """q'' at 40 digits (the derived M and F, neither structured nor split, evaluated
    and solved by mpmath) and cond(M), per state (columns of y): the reference the
    structured solve and the split forcing are checked against."""
    import mpmath
    import sympy

    eq = model.equations
    symbols = [*eq.state, *eq.lagrangian.parameters.values()]
    mass, forcing = sympy.lambdify(symbols, eq.mass, "mpmath"), sympy.lambdify(symbols, eq.forcing, "mpmath")
    size = y.shape[1]
    values = [np.broadcast_to(v, (size,)) for v in params.arrays(model.parameter_names)]
    out, cond = np.empty((model.n_dof, size)), np.empty(size)
    with mpmath.workdps(40):
        for k in range(size):
            point = [mpmath.mpf(float(x)) for x in (*y[:, k], *[v[k] for v in values])]
            m = mpmath.matrix(mass(*point))
            out[:, k] = [float(x) for x in mpmath.lu_solve(m, mpmath.matrix(forcing(*point)))]
            cond[k] = np.linalg.cond(np.array(m.tolist(), dtype=float))
    return out, cond


def derived_accelerations(model, params, y) -> np.ndarray:
    """q'' (N, n) from the derived M and F (lambdified, neither structured nor split)
    and numpy's dense solve, per state (columns of y): the plain reference for models
    of few parameters, at double precision."""
    import sympy

    eq = model.equations
    symbols = [*eq.state, *eq.lagrangian.parameters.values()]
    mass, forcing = sympy.lambdify(symbols, eq.mass, "numpy"), sympy.lambdify(symbols, eq.forcing, "numpy")
    arrays = [np.broadcast_to(v, (y.shape[1],)) for v in params.arrays(model.parameter_names)]
    out = np.empty((model.n_dof, y.shape[1]))
    for k in range(y.shape[1]):
        point = [*y[:, k], *(values[k] for values in arrays)]
        out[:, k] = np.linalg.solve(np.array(mass(*point), dtype=float), np.array(forcing(*point), dtype=float).ravel())
    return out
