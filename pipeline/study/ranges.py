"""The physical range of every results column, as data, and the check of a table against it.

What each column means is stated in ``store.columns_for`` (units, descriptions),
``pipeline.study.simulate.feature_columns`` and ``pipeline.classification.features``;
``RULES`` says which values each can hold as the writer makes them: amplitudes and
speeds are maxima of absolute values (>= 0, never infinite: a run that leaves the
escape radius or goes non-finite is frozen at its last state inside, see
``pipeline.engines.numpy_engine``); standard errors, spreads and Floquet
moduli are non-negative; periods, the step and the duration are positive; times of
events are >= 0; counts are non-negative whole numbers; a feature that was not
measured is NaN where its description says so. Booleans and categories are checked
by their type (``store._check_frame``, ``chunks.check_rows``: labels from their
category lists), grid values by the grid (finite). Growth rates and the linear
abscissa carry a sign and may be NaN: only +-inf is refused.

A table read back from disk breaks a rule -> one line naming the column, the first
bad row, its value and the allowed range (``RangeViolation``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Rule:
    """Values ``low <= x <= high`` (``low < x`` when ``open_low``), whole numbers when
    ``integer``, NaN allowed when ``nan``."""

    low: float = -math.inf
    high: float = math.inf
    open_low: bool = False
    nan: bool = False
    integer: bool = False

    def allowed(self, values: np.ndarray) -> np.ndarray:
        """Per value: whether the rule allows it (never +-inf: every bound is finite
        or open)."""
        values = np.asarray(values)
        with np.errstate(invalid="ignore"):
            ok = (values > self.low) if self.open_low else (values >= self.low)
            ok &= values <= self.high
            if values.dtype.kind == "f":
                ok &= ~np.isinf(values)
                if self.integer:
                    ok &= values == np.round(values)
                if self.nan:
                    ok |= np.isnan(values)
        return ok

    def text(self) -> str:
        low = "" if math.isinf(self.low) else f"{'>' if self.open_low else '>='} {self.low:g}"
        high = "" if math.isinf(self.high) else f"<= {self.high:g}"
        bound = " and ".join(part for part in (low, high) if part) or "any finite value"
        kind = "a whole number " if self.integer else ""
        return f"{kind}{bound}{' or NaN' if self.nan else ''}"


#: Non-negative and finite (a maximum of absolute values), NaN allowed.
AMPLITUDE = Rule(low=0.0, nan=True)
#: Any finite number or NaN (a signed rate).
SIGNED = Rule(nan=True)
#: A non-negative whole number (a count of an int64 column).
COUNT = Rule(low=0.0, integer=True)
#: Positive and finite, NaN where not measured.
POSITIVE_OR_NAN = Rule(low=0.0, open_low=True, nan=True)
#: Positive and finite, always measured.
POSITIVE = Rule(low=0.0, open_low=True)
#: Non-negative and finite, NaN where the event never happened or was not measured.
NON_NEGATIVE_OR_NAN = Rule(low=0.0, nan=True)
#: Non-negative and finite.
NON_NEGATIVE = Rule(low=0.0)
#: A fraction in [0, 1], NaN where not measured.
FRACTION_OR_NAN = Rule(low=0.0, high=1.0, nan=True)

#: Column -> rule, for the columns every model has (``amplitude_<q>`` below).
RULES: dict[str, Rule] = {
    "point": NON_NEGATIVE,
    "growth_rate": SIGNED,
    "growth_rate_stderr": NON_NEGATIVE_OR_NAN,
    "late_growth_rate": SIGNED,
    "late_growth_rate_stderr": NON_NEGATIVE_OR_NAN,
    "period": POSITIVE_OR_NAN,
    "escape_time": NON_NEGATIVE_OR_NAN,
    "decay_time": NON_NEGATIVE_OR_NAN,
    "start_amplitude": AMPLITUDE,
    "initial_amplitude": AMPLITUDE,
    "settled_amplitude": AMPLITUDE,
    "peak_amplitude": AMPLITUDE,
    "envelope_spread": FRACTION_OR_NAN,
    "envelope_groups": COUNT,
    "settled_duration": NON_NEGATIVE,
    "crossings": COUNT,
    "turns": COUNT,
    "final_speed": AMPLITUDE,
    "cycle_period": POSITIVE_OR_NAN,
    "cycle_amplitude": AMPLITUDE,
    "floquet_max": NON_NEGATIVE_OR_NAN,
    "t_end_used": POSITIVE,
    "dt": POSITIVE,
    "linear_abscissa": SIGNED,
}
#: Rule of each column named by a prefix and a coordinate (``amplitude_q1``...).
PREFIX_RULES: dict[str, Rule] = {"amplitude_": AMPLITUDE}


def rule_for(name: str) -> Rule | None:
    """The rule of column ``name`` (None: checked by its type or by the grid)."""
    if name in RULES:
        return RULES[name]
    return next((rule for prefix, rule in PREFIX_RULES.items() if name.startswith(prefix)), None)


class RangeViolation(ValueError):
    """A column holds a value its rule does not allow; ``str()`` names the column,
    the first bad row, its value and the rule (not the file: the caller adds it)."""


def check_ranges(columns: Mapping[str, np.ndarray] | Callable[[str], np.ndarray], names: list[str]) -> None:
    """Every column of ``names`` that has a rule holds only values it allows;
    ``columns`` maps a name (or is called with it) to its values. RangeViolation
    for the first column, in ``names`` order, that does not."""
    get = columns if callable(columns) else columns.__getitem__
    for name in names:
        rule = rule_for(name)
        if rule is None:
            continue
        values = np.asarray(get(name))
        bad = np.flatnonzero(~rule.allowed(values))
        if bad.size:
            row = int(bad[0])
            raise RangeViolation(
                f"column {name} has {values[row].item()!r} at row {row} ({bad.size} of {values.size} rows); "
                f"allowed: {rule.text()}"
            )
