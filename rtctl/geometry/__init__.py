"""Polytopes and finite unions of polytopes (cddlib, HiGHS, Qhull): the layer below
``rtctl.control`` and ``rtctl.certify``.

Modules, one job each: :mod:`~rtctl.geometry.polytope` (the :class:`Polytope` value type
and its operations), :mod:`~rtctl.geometry.union` (:class:`PolytopeUnion`, region
differences), :mod:`~rtctl.geometry.canonical` (affine hull, implicit equalities,
generators, sampling), :mod:`~rtctl.geometry.representation` (H <-> V conversions and
redundancy removal with Qhull and cddlib), :mod:`~rtctl.geometry.lp` (certified LPs) and
:mod:`~rtctl.geometry.rows` (row helpers). Nothing here imports ``rtctl.control`` or
``rtctl.certify``.
"""

from rtctl.geometry.polytope import TOL, VREP_MAX_DIM, Polytope, convex_hull
from rtctl.geometry.union import PolytopeUnion, regiondiff

__all__ = ["TOL", "VREP_MAX_DIM", "Polytope", "PolytopeUnion", "convex_hull", "regiondiff"]
