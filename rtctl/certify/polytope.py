"""Compatibility shim: the polytopes moved to :mod:`rtctl.geometry.polytope`.

Kept only so that branches written against ``rtctl.certify.polytope`` merge unchanged; the
lead removes this module after all branches have merged. New code imports
``rtctl.geometry`` (this module is a leaf re-export: it adds nothing).
"""

from rtctl.geometry.polytope import TOL, VREP_MAX_DIM, Polytope, convex_hull
from rtctl.geometry.rows import unique_rows as _unique_rows  # noqa: F401 (used by older tests)

__all__ = ["TOL", "VREP_MAX_DIM", "Polytope", "convex_hull"]
