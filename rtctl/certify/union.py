"""Compatibility shim: unions of polytopes moved to :mod:`rtctl.geometry.union`.

Kept only so that branches written against ``rtctl.certify.union`` merge unchanged; the
lead removes this module after all branches have merged. New code imports
``rtctl.geometry`` (this module is a leaf re-export: it adds nothing).
"""

from rtctl.geometry.union import PolytopeUnion, regiondiff

__all__ = ["PolytopeUnion", "regiondiff"]
