"""The outcomes of the periodic-orbit search per run (``periodic.find_cycles``'s
``cycle_status``), each with its meaning: a leaf table (it imports nothing), so that
the results' description (``pipeline.study.cycle_status``) states them without
importing the search and its physics."""

from __future__ import annotations

#: Outcomes per run (the ``cycle_status`` column), in category order.
STATUSES: dict[str, str] = {
    "converged": "a periodic orbit was found (the residual is below the tolerance)",
    "equilibrium": "the orbit shrank to a point (oscillation below amplitude_floor): no cycle",
    "decaying": "the oscillation decays at the linear rate of the stable equilibrium: the run is in its basin",
    "no_period": "no period guess was given and none could be measured (q1 did not oscillate)",
    "failed": "the flow left the finite numbers, the Newton matrix was singular or T left its range",
    "not_converged": "Newton did not bring the residual below the tolerance (max_iterations, or stalled)",
    "too_long": "not shot: its Newton would integrate each lane for more RK4 steps than CycleSettings.step_budget",
}
