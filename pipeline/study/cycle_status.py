"""The values of the results' ``cycle_status`` column and what each means: a table
that imports only the leaf ``pipeline.analysis.shooting_status``, so the store can
describe the column without importing the simulation (``pipeline.study.simulate``),
the shooting and their physics.

A run's ``cycle_status`` is NOT_SHOT where it was no certification candidate (or a
step check's finer run, never shot); a candidate's is its shooting's outcome
(SHOOTING_STATUSES, the outcomes ``pipeline.analysis.periodic.find_cycles`` returns:
'too_long' where its Newton would cost more RK4 steps per lane than
solver.max_steps, so it was not shot and keeps its label uncertified), or COARSE
where a converged orbit's refinement stopped at its budget.
"""

from __future__ import annotations

from pipeline.analysis.shooting_status import STATUSES

#: Outcomes of the shooting per run, in category order, each with its meaning
#: (the search's own table).
SHOOTING_STATUSES: dict[str, str] = STATUSES
#: ``cycle_status`` of a run that was no certification candidate (or a step check's
#: finer run, never shot).
NOT_SHOT = "not_shot"
#: ``cycle_status`` of a converged orbit whose refinement (step doublings) stopped
#: at CycleSettings.refine_budget: certified (or not) at its coarser step.
COARSE = "converged_coarse"
#: The status of a candidate not shot because its Newton is too costly.
TOO_LONG = "too_long"
#: Every value of ``cycle_status``, in category order.
CYCLE_STATUSES: tuple[str, ...] = (NOT_SHOT, *SHOOTING_STATUSES, COARSE)
#: What each ``cycle_status`` means (the results column's description says it).
CYCLE_STATUS_MEANINGS: dict[str, str] = {
    NOT_SHOT: "not a certification candidate (undamped, escaped, stopped as decayed, or certify off)",
    **SHOOTING_STATUSES,
    COARSE: "converged, but its refinement would exceed CycleSettings.refine_budget: period, amplitude and "
    "Floquet multipliers at the coarser step",
}
