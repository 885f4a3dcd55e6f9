"""The one place a consumer gets its explicit-table evaluator from.

``table_evaluator(table, generated_path=...)`` returns a
:class:`rtctl.control.explicit.evaluate.TableEvaluator`: ``evaluate_raw(list of floats)`` ->
(u tuple, region, inside_certified), the result of ``ExplicitTable.evaluate``. It is the
generated Python of the table when it is faster (a shipped file, hash-checked against the
table and refused when stale, or code generated here), the generic evaluator otherwise;
``ev.reason`` says which and why (SIGNALS.md, "Explicit table evaluation").
Not real-time safe (a task's ``configure``); the evaluator it returns is, after ``warm()``.
"""

from __future__ import annotations

import os

from rtctl.control.explicit.table import ExplicitTable
from rtctl.control.explicit.evaluate import TableEvaluator, load_evaluator


def table_evaluator(table: ExplicitTable, generated_path: str | os.PathLike | None = None,
                    prefer: str = "auto") -> TableEvaluator:
    """The evaluator for ``table`` (``prefer``: "auto" | "generic" | "python"), warmed."""
    ev = load_evaluator(table, prefer=prefer, generated_path=generated_path)
    ev.warm()
    return ev
