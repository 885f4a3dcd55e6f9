"""The one place a consumer gets its explicit-table evaluator from.

``table_evaluator(table)`` returns a callable θ -> TableResult(u, region, inside_certified).
Today that is the generic numpy point location :meth:`ExplicitTable.evaluate`; the generated
code of the hotpath branch (same result, straight-line code) replaces it by changing the
single ``return`` line below (SIGNALS.md, "Explicit table evaluation").
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from rtctl.control.explicit_table import ExplicitTable, TableResult

TableEvaluator = Callable[[np.ndarray], TableResult]


def table_evaluator(table: ExplicitTable) -> TableEvaluator:
    """θ -> (u, region, inside_certified) for ``table`` (real-time safe callable)."""
    return table.evaluate
