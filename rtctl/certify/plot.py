"""Figures of polytopes and unions of polytopes (2-D filled polygons, 3-D facet meshes).

Rendering uses matplotlib's Agg canvas through :class:`matplotlib.figure.Figure` directly, so
no display is needed and no global backend is switched. Sets of higher dimension are first
projected onto the chosen coordinates; unbounded sets are clipped to the view box.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Polygon
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from rtctl.geometry.polytope import Polytope
from rtctl.geometry.union import PolytopeUnion

__all__ = ["plot_polytopes"]

SetLike = Polytope | PolytopeUnion


def plot_polytopes(
    polys: SetLike | Sequence[SetLike],
    labels: Sequence[str | None] | None = None,
    colors: Sequence[str | tuple] | None = None,
    path: str | os.PathLike | None = None,
    title: str | None = None,
    axis_labels: Sequence[str] | None = None,
    *,
    dims: Sequence[int] | None = None,
    alpha: float = 0.35,
    view: tuple[Sequence[float], Sequence[float]] | None = None,
    figsize: tuple[float, float] = (6.0, 5.0),
    dpi: int = 120,
) -> Path | Figure:
    """Draw sets in 1-, 2- or 3-D and write a PNG to ``path`` (returns the Path).

    ``polys``: polytopes and/or unions, drawn in order (later ones on top); ``labels`` and
    ``colors`` go one per entry. ``dims``: coordinates to show (default: all when the
    dimension is at most 3, else the first two); other coordinates are projected out.
    ``view``: (lower, upper) of the view box; default: the bounding box of the bounded sets,
    padded by 5 %. Without ``path`` the :class:`~matplotlib.figure.Figure` is returned.
    """
    entries = [polys] if isinstance(polys, (Polytope, PolytopeUnion)) else list(polys)
    if not entries:
        raise ValueError("nothing to plot")
    n = entries[0].dim
    for e in entries:
        if not isinstance(e, (Polytope, PolytopeUnion)):
            raise TypeError(f"expected Polytope or PolytopeUnion, got {type(e).__name__}")
        if e.dim != n:
            raise ValueError(f"all sets must live in the same space, got dimensions {n} and {e.dim}")
    if labels is not None and len(labels) != len(entries):
        raise ValueError(f"{len(entries)} sets but {len(labels)} labels")
    if colors is not None and len(colors) != len(entries):
        raise ValueError(f"{len(entries)} sets but {len(colors)} colors")
    dims = list(range(n)) if dims is None and n <= 3 else list(dims) if dims is not None else [0, 1]
    d = len(dims)
    if not 1 <= d <= 3:
        raise ValueError(f"can only draw 1, 2 or 3 coordinates, got dims={dims}")
    if axis_labels is not None and len(axis_labels) != d:
        raise ValueError(f"{d} coordinates shown but {len(axis_labels)} axis labels")
    palette = colormaps["tab10"]
    cols = [to_rgba(colors[i]) if colors is not None else palette(i % 10) for i in range(len(entries))]

    # members projected onto the shown coordinates
    projected: list[list[Polytope]] = []
    for e in entries:
        members = e.polytopes if isinstance(e, PolytopeUnion) else (e,)
        out = []
        for P in members:
            if P.is_empty():
                continue
            out.append(P if dims == list(range(n)) else P.project(dims))
        projected.append(out)

    lo, hi = _view_box(projected, d, view)
    box = Polytope.box(lo, hi)

    fig = Figure(figsize=figsize, dpi=dpi)
    ax = fig.add_subplot(projection="3d") if d == 3 else fig.add_subplot()
    handles = []
    for i, members in enumerate(projected):
        color = cols[i]
        for P in members:
            Pc = P if P.is_bounded() else (P & box)
            if Pc.is_empty():
                continue
            if d == 1:
                _draw_1d(ax, Pc, i, color, alpha)
            elif d == 2:
                _draw_2d(ax, Pc, color, alpha)
            else:
                _draw_3d(ax, Pc, color, alpha)
        if labels is not None and labels[i]:
            handles.append(Patch(facecolor=_fade(color, alpha), edgecolor=color, label=labels[i]))

    if d == 1:
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(-0.5, len(projected) - 0.5)
        ax.set_yticks(range(len(projected)))
        ax.set_yticklabels([lab or "" for lab in labels] if labels is not None else [""] * len(projected))
    else:
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        if d == 3:
            ax.set_zlim(lo[2], hi[2])
    names = list(axis_labels) if axis_labels is not None else [f"x{j + 1}" for j in dims]
    ax.set_xlabel(names[0])
    if d >= 2:
        ax.set_ylabel(names[1])
    if d == 3:
        ax.set_zlabel(names[2])
    if title:
        ax.set_title(title)
    if handles:
        ax.legend(handles=handles, loc="best")
    if d < 3:
        ax.grid(True, alpha=0.3)
    if path is None:
        return fig
    path = Path(path)
    fig.savefig(path, format="png", bbox_inches="tight")
    return path


def _fade(color, alpha):
    r, g, b, _ = to_rgba(color)
    return (r, g, b, alpha)


def _view_box(projected, d, view):
    if view is not None:
        lo = np.asarray(view[0], dtype=float).ravel()
        hi = np.asarray(view[1], dtype=float).ravel()
        if lo.shape != (d,) or hi.shape != (d,) or np.any(lo >= hi):
            raise ValueError(f"view must be (lower, upper) with {d} increasing entries each")
        return lo, hi
    lo = np.full(d, np.inf)
    hi = np.full(d, -np.inf)
    for members in projected:
        for P in members:
            if P.is_bounded():
                l, h = P.bounding_box()
                lo, hi = np.minimum(lo, l), np.maximum(hi, h)
            else:  # use whatever finite bounds an unbounded set has
                l, h = P.bounding_box()
                lo = np.minimum(lo, np.where(np.isfinite(l), l, lo))
                hi = np.maximum(hi, np.where(np.isfinite(h), h, hi))
    lo = np.where(np.isfinite(lo), lo, -1.0)
    hi = np.where(np.isfinite(hi), hi, 1.0)
    span = np.maximum(hi - lo, 1e-9)
    pad = np.where(hi - lo > 1e-9, 0.05 * span, 1.0)
    return lo - pad, hi + pad


def _ordered_polygon(V: np.ndarray) -> np.ndarray:
    """Vertices of a planar convex polygon (in R^2 or R^3) in cyclic order."""
    c = V.mean(axis=0)
    X = V - c
    if V.shape[1] == 2:
        ang = np.arctan2(X[:, 1], X[:, 0])
    else:
        _, _, Vt = np.linalg.svd(X)
        Y = X @ Vt[:2].T
        ang = np.arctan2(Y[:, 1], Y[:, 0])
    return V[np.argsort(ang)]


def _draw_1d(ax, P, row, color, alpha):
    V = P.vertices[:, 0]
    a, b = V.min(), V.max()
    if b - a <= 0:
        ax.plot([a], [row], "o", color=color)
    else:
        ax.barh(row, b - a, left=a, height=0.6, color=_fade(color, alpha), edgecolor=color)


def _draw_2d(ax, P, color, alpha):
    V = P.vertices
    k = P.affine_dim()
    if k == 0:
        ax.plot(V[:1, 0], V[:1, 1], "o", color=color)
    elif k == 1:
        ends = V[[np.argmin(V @ (V[-1] - V[0])), np.argmax(V @ (V[-1] - V[0]))]]
        ax.plot(ends[:, 0], ends[:, 1], "-", color=color, linewidth=2)
    else:
        ax.add_patch(Polygon(_ordered_polygon(V), closed=True, facecolor=_fade(color, alpha), edgecolor=color))


def _draw_3d(ax, P, color, alpha):
    V = P.vertices
    k = P.affine_dim()
    if k == 0:
        ax.scatter(V[:1, 0], V[:1, 1], V[:1, 2], color=color)
        return
    if k == 1:
        u = V[-1] - V[0]
        ends = V[[np.argmin(V @ u), np.argmax(V @ u)]]
        ax.plot(ends[:, 0], ends[:, 1], ends[:, 2], "-", color=color, linewidth=2)
        return
    if k == 2:
        faces = [_ordered_polygon(V)]
    else:
        R = P.remove_redundancy()
        faces = []
        for a, b in zip(R.A, R.b):
            F = V[np.abs(V @ a - b) <= 1e-7 * max(1.0, abs(b))]
            if len(F) >= 3:
                faces.append(_ordered_polygon(F))
    ax.add_collection3d(
        Poly3DCollection(faces, facecolors=[_fade(color, alpha)], edgecolors=[color], linewidths=0.6)
    )
