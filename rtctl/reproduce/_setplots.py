"""3-D set plots for the certification reproductions (figs. 3.3, 3.4, 3.6(b)).

LOCAL STAND-IN: ``rtctl/certify/plot.py`` (plot_polytopes) was not in the checkout when these
reproductions were written; this draws a bounded 3-D :class:`Polytope` from its vertices
(faces of their convex hull, drawing only — no set operation) on a matplotlib Agg canvas.
Replace with ``rtctl.certify.plot`` once it lands.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection
from scipy.spatial import ConvexHull

from rtctl.certify.polytope import Polytope


def _faces(P: Polytope) -> list[np.ndarray]:
    V = P.vertices
    if len(V) < 4 or P.affine_dim() < 3:
        return []
    hull = ConvexHull(V)
    faces = []
    # merge coplanar simplices into polygons (group by facet equation)
    eqs = np.round(hull.equations, 6)
    _, groups = np.unique(eqs, axis=0, return_inverse=True)
    for g in np.unique(groups):
        idx = np.unique(hull.simplices[groups.ravel() == g].ravel())
        pts = V[idx]
        c = pts.mean(axis=0)
        nrm = hull.equations[np.flatnonzero(groups.ravel() == g)[0], :3]
        a = np.cross(nrm, [1.0, 0.0, 0.0])
        if np.linalg.norm(a) < 1e-6:
            a = np.cross(nrm, [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(nrm, a)
        ang = np.arctan2((pts - c) @ b, (pts - c) @ a)
        faces.append(pts[np.argsort(ang)])
    return faces


def plot_sets_3d(
    path: Path,
    layers: list[tuple[Polytope, str, str, float]],
    *,
    axis_labels: tuple[str, str, str],
    title: str,
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0),
    points: list[tuple[np.ndarray, str, str]] = (),
) -> Path:
    """Write a PNG of 3-D polytopes; ``layers`` are (set, colour, label, alpha), drawn in order,
    ``points`` (xyz, colour, label) are marked on top (e.g. a counterexample state)."""
    with warnings.catch_warnings():
        # mplot3d's autoscaling overflows on the empty initial data limits of a fresh axis
        warnings.simplefilter("ignore", RuntimeWarning)
        return _plot(path, layers, axis_labels, title, scale, points)


def _plot(path, layers, axis_labels, title, scale, points) -> Path:
    fig = Figure(figsize=(7.0, 6.0), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111, projection="3d")
    s = np.asarray(scale, dtype=float)
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    handles = []
    for P, colour, label, alpha in layers:
        if P is None or P.is_empty():
            continue
        faces = [f * s for f in _faces(P)]
        if not faces:
            continue
        coll = Poly3DCollection(faces, facecolor=colour, edgecolor="k", linewidths=0.3, alpha=alpha)
        ax.add_collection3d(coll)
        V = P.vertices * s
        lo = np.minimum(lo, V.min(axis=0))
        hi = np.maximum(hi, V.max(axis=0))
        from matplotlib.patches import Patch

        handles.append(Patch(facecolor=colour, edgecolor="k", alpha=alpha, label=label))
    for xyz, colour, label in points:
        p = np.asarray(xyz, dtype=float) * s
        handles.append(ax.scatter([p[0]], [p[1]], [p[2]], color=colour, s=40, marker="x", label=label))
    if np.all(np.isfinite(lo)):
        pad = 0.05 * (hi - lo)
        ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
        ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
        ax.set_zlim(lo[2] - pad[2], hi[2] + pad[2])
    ax.set_xlabel(axis_labels[0])
    ax.set_ylabel(axis_labels[1])
    ax.set_zlabel(axis_labels[2])
    ax.set_title(title, fontsize=9)
    if handles:
        ax.legend(handles=handles, loc="upper left", fontsize=8)
    ax.view_init(elev=22, azim=-60)
    path = Path(path)
    fig.savefig(path)
    return path
