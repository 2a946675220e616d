"""The example of docs/adding_a_model.md: an inverted pendulum on a torsion spring
under gravity and a partially tangential tip load (one link), stated as its energies
only. The load's line of action turns by alpha q with the bar: alpha = 1 is a
follower load (no moment about the pin), alpha = 0 a dead load."""

import sympy

from pipeline.models.spec import Lagrangian, ParameterSpec, coordinate_symbols, parameter_symbols

NAME = "pendulum"
DESCRIPTION = "one bar on a torsion spring under gravity and a partially tangential tip load"
PARAMETERS = (
    ParameterSpec("lam", r"\lambda", "", 0.0, "tip load F L / k"),
    ParameterSpec("mu", r"\mu", "1/s", 0.1, "damping b / (m L^2)", lower=0.0, damping=True),
    ParameterSpec("c", "c", "1/s²", 1.0, "spring k / (m L^2)", lower=0.0, lower_inclusive=False),
    ParameterSpec("gamma", r"\gamma", "1/s²", 0.0, "gravity g / L"),
    ParameterSpec("alpha", r"\alpha", "", 0.5, "tangency of the load: 1 follower, 0 dead load"),
)
INITIAL = {"q1_0": 0.01, "v1_0": 0.0}


def lagrangian(n_links: int = 1) -> Lagrangian:
    (q,), (v,) = coordinate_symbols(1)
    p = parameter_symbols(PARAMETERS)
    return Lagrangian(
        coordinates=(q,),
        velocities=(v,),
        parameters=p,
        kinetic=v**2 / 2,
        potential=p["c"] * q**2 / 2 + p["gamma"] * sympy.cos(q),
        dissipation=p["mu"] * v**2 / 2,
        forces=(p["lam"] * p["c"] * sympy.sin((1 - p["alpha"]) * q),),
    )
