"""Quality figures that a test bounds, written so a margin sweep can see them.

``check("moved", share, ">", 0.8)`` is ``assert share > 0.8`` in the suite. When
``SELFSAMPLE_MARGINS`` names a file (``python -m tests.engine.margins --sweep``
sets it), the figure is appended there instead and the test goes on, so every
figure of every seed is recorded, passing or not, and the sweep reports how far
each sits from its bound.
"""

from __future__ import annotations

import json
import operator
import os

MARGINS_ENV = "SELFSAMPLE_MARGINS"
COMPARE = {"<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge}


def check(figure: str, value: float, op: str, bound: float) -> None:
    """Assert ``value op bound``, or record it under a sweep."""
    value = float(value)
    record = os.environ.get(MARGINS_ENV)
    if record is None:
        assert COMPARE[op](value, bound), f"{figure} = {value:.4g}, asked {op} {bound:g}"
        return
    test = os.environ.get("PYTEST_CURRENT_TEST", "?").rsplit(" ", 1)[0]
    row = {"test": test, "figure": figure, "value": value, "op": op, "bound": bound}
    with open(record, "a", encoding="utf-8") as out:
        out.write(json.dumps(row) + "\n")
