"""The cycle_status table: importing only leaves (the shooting's outcome table), the
same shooting outcomes as the periodic-orbit search, every status explained."""

from __future__ import annotations

import ast
from pathlib import Path

from pipeline.analysis.periodic import STATUSES
from pipeline.study import cycle_status


def _imports(module) -> list[str]:
    tree = ast.parse(Path(module.__file__).read_text())
    imported = [alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names]
    return imported + [node.module or "" for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)]


def test_it_imports_only_the_shooting_outcomes_which_import_nothing():
    from pipeline.analysis import shooting_status

    assert _imports(cycle_status) == ["__future__", "pipeline.analysis.shooting_status"]
    assert _imports(shooting_status) == ["__future__"]


def test_its_shooting_outcomes_are_the_searchs_own_table():
    assert cycle_status.SHOOTING_STATUSES is STATUSES


def test_every_status_once_in_category_order_each_with_a_meaning():
    statuses = cycle_status.CYCLE_STATUSES
    assert statuses[0] == cycle_status.NOT_SHOT and statuses[-1] == cycle_status.COARSE
    assert len(set(statuses)) == len(statuses) == len(STATUSES) + 2
    assert cycle_status.TOO_LONG in statuses
    assert list(cycle_status.CYCLE_STATUS_MEANINGS) == list(statuses)
    assert all(meaning for meaning in cycle_status.CYCLE_STATUS_MEANINGS.values())
