"""Test helper: chains of one's own (models not shipped), to check that the structured
solves follow their rules, not the shipped chain's name: n links pinned at the base,
point masses at the joints, rotary inertias of the links, unit springs and dampers
at the joints, a follower force lam at the tip; parameters lam and m (zero allowed)."""

from __future__ import annotations

from pathlib import Path

import sympy

from pipeline.models.model import Definition, Model
from pipeline.models.spec import Lagrangian, ParameterSpec, coordinate_symbols, parameter_symbols

USER_PARAMETERS = (
    ParameterSpec("lam", r"\lambda", "", 1.0, "follower load", lower=-1e6, upper=1e6),
    ParameterSpec("m", "m", "", 1.0, "tip mass (zero allowed)", lower=0.0, upper=1e6),
)


def parameters() -> dict[str, sympy.Symbol]:
    """The symbols lam and m."""
    return parameter_symbols(USER_PARAMETERS)


def chain(n: int, masses, inertias, parameters, lengths=None) -> Lagrangian:
    """The Lagrangian of n links (unit lengths unless ``lengths``) with point ``masses``
    at the joints and rotary ``inertias`` of the links."""
    lengths = [1] * n if lengths is None else lengths
    q, v = coordinate_symbols(n)
    zero = sympy.Integer(0)
    kinetic = zero
    for i in range(n):
        x_rate = sum((lengths[j] * sympy.cos(q[j]) * v[j] for j in range(i + 1)), zero)
        y_rate = sum((-lengths[j] * sympy.sin(q[j]) * v[j] for j in range(i + 1)), zero)
        kinetic += masses[i] * (x_rate**2 + y_rate**2) / 2 + inertias[i] * v[i] ** 2 / 2
    relative = [q[0]] + [q[i] - q[i - 1] for i in range(1, n)]
    rates = [v[0]] + [v[i] - v[i - 1] for i in range(1, n)]
    potential = sum((r**2 for r in relative), zero) / 2
    dissipation = sum((r**2 for r in rates), zero) / 20
    forces = tuple(parameters["lam"] * sympy.sin(q[j] - q[-1]) for j in range(n))
    return Lagrangian(tuple(q), tuple(v), parameters, kinetic, potential, dissipation, forces)


def free_tip_chain(n: int) -> Lagrangian:
    """Unit links, masses 2, ..., 2, m: of the chain's form, M0 singular at m = 0."""
    p = parameters()
    return chain(n, [sympy.Integer(2)] * (n - 1) + [p["m"]], [0] * n, p)


def user_model(name: str, lagrangian, variant: str, n_links: int, source: Path, low: int = 2) -> Model:
    """A Model of ``lagrangian`` (a function of n, stated in the file ``source``, whose
    text enters the generated code's digest) registered nowhere, as ``variant`` with
    ``n_links`` links (allowed: ``low`` to 8)."""
    definition = Definition(name=name, description=name, parameters=USER_PARAMETERS, lagrangian=lagrangian,
                            initial=lambda n: {**{f"q{i}_0": 0.01 for i in range(1, n + 1)},
                                               **{f"v{i}_0": 0.0 for i in range(1, n + 1)}},
                            n_links_range=(low, 8), default_n_links=n_links, source=source)  # fmt: skip
    return Model(definition, variant, n_links)
