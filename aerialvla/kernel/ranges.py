"""One rule for a number read from a file a user wrote (a curation config, a training config, an
AirSim settings.json): finite, and within its bounds; every reader words the refusal the same way."""

from __future__ import annotations

import math
from typing import Any


def number_problem(value: Any, low: float = -math.inf, high: float = math.inf, *, low_ok: bool = True,
                   high_ok: bool = True) -> str | None:
    """None when `value` is a finite number (not a bool) within [low, high] (an end excluded when
    its `_ok` is False), else what it must be: "a finite number in [0, 1)", "a finite number > 0"."""
    if (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            and (low <= value if low_ok else low < value) and (value <= high if high_ok else value < high)):
        return None
    if math.isinf(low) and math.isinf(high):
        return "a finite number"
    if math.isinf(high):
        return f"a finite number {'>=' if low_ok else '>'} {low:g}"
    return f"a finite number in {'[' if low_ok else '('}{low:g}, {high:g}{']' if high_ok else ')'}"
