"""What generated table code tests, decided offline (the numerics behind ``table_codegen``).

For each critical region r of an explicit table the generated code needs (eq. 3.19–3.20):

* the region test H_r θ ≤ K_r + tol (tol = the table's ``point_tol``), its rows ordered so
  that a θ of another region fails early (greedy, on a sample of X_F) — the test is a
  conjunction, so the order changes the cost, never the answer;
* the affine law F_r θ + G_r of the applied input(s) and the input box;
* the certified-set answer "∃ piece P of the certified union with A_P θ ≤ b_P + tol" for θ
  that passed the region test, as a small decision tree (``CertNode``) over the pieces' own
  rows: each inner node is one of those row tests; a leaf is True (the leaf's cell lies in
  one piece), False (it meets none) or a residual "any of these pieces" test, likeliest
  piece first. A piece leaves a cell, or one of its rows is dropped, only when that is
  certain: by a split on that very row, by vertex bounds / an LP on the cell with a safety
  margin ``MARGIN``, or — the one approximation — because the row coincides with a facet of
  the region to within ``FACET_EPS`` = 1e-12 (certified pieces from algorithm 6 lie inside
  one region and share most of its facets up to ~1e-10 of round-off): the answer can then
  differ from the full union test only for θ in a band no wider than ~1e-12 at the outer
  edge of the region's tolerance band. Splits are kept only where the sample says they save
  row tests (``MIN_GAIN``).

For a per-region certificate (every piece carries its controller region: algorithm 6) region
r's tree is built over r's own pieces only — the answer ``ExplicitTable.evaluate`` gives —
otherwise over every piece whose bounding box meets the region. ``TablePlan.piece_rank``
orders the pieces by the sample mass they answer for, so a size-limited generated module can
carry the best-ranked ones (``table_codegen.python_source``).

Exactness is checked by the tests against ``ExplicitTable.evaluate`` on random parameters
and on region boundaries.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rtctl.geometry.polytope import Polytope
from rtctl.control.explicit.table import ExplicitTable
from rtctl.errors import ModelError

from rtctl.control.explicit.codegen_options import LOCATIONS  # noqa: F401 (re-exported)
SEQUENTIAL_MAX_REGIONS = 16  # "auto": sequential tests up to this many regions, the table's tree above
MARGIN = 1e-6  # safety margin on LP / vertex answers used to simplify (their errors are ~1e-9)
FACET_EPS = 1e-12  # a piece row this close to a facet of its region counts as that facet (see plan_table)
MAX_CERT_DEPTH = 12
MIN_SPLIT_POINTS = 40  # a cell with fewer sample points is not split further
MIN_GAIN = 0.25  # a split must save this many row tests per sample point
SAMPLE_POINTS = 2000


@dataclass
class CertNode:
    """Certified-set decision for θ in one region: "true" | "false" | "any" | "split"."""

    kind: str
    pieces: list = field(default_factory=list)  # "any": [(A, rhs)], OR over pieces of AND of rows
    ids: list = field(default_factory=list)  # "any": the certified-set piece index of each entry
    a: np.ndarray | None = None  # "split": a·θ ≤ rhs → left, else right
    rhs: float = 0.0
    left: "CertNode | None" = None
    right: "CertNode | None" = None

    def depth(self) -> int:
        return 0 if self.kind != "split" else 1 + max(self.left.depth(), self.right.depth())

    def n_nodes(self) -> int:
        return 1 if self.kind != "split" else 1 + self.left.n_nodes() + self.right.n_nodes()


@dataclass
class RegionCode:
    rows: np.ndarray  # (k, p) region H-rep rows, in test order
    rhs: np.ndarray  # (k,) K + point_tol
    F: np.ndarray  # (n_inputs, p) law of the applied input(s)
    G: np.ndarray  # (n_inputs,)
    cert: CertNode = field(default_factory=lambda: CertNode("false"))


@dataclass
class TablePlan:
    sha256: str
    n_params: int
    n_inputs: int
    parameter_names: list
    location: str  # "sequential" | "tree"
    regions: list  # RegionCode per region index
    u_lo: float
    u_hi: float
    tree: dict | None = None  # the table's search tree arrays (tree mode)
    stats: dict = field(default_factory=dict)
    piece_rank: np.ndarray | None = None  # piece index -> rank (0 = most sample mass): code for the hottest first


# ------------------------------------------------------------------------------------------
# small geometry helpers (conservative: "unknown" never simplifies anything)
# ------------------------------------------------------------------------------------------


def _feasible(A: np.ndarray, b: np.ndarray) -> bool:
    """False only when {Aθ ≤ b} is certainly empty (HiGHS says infeasible)."""
    from scipy.optimize import linprog

    res = linprog(np.zeros(A.shape[1]), A_ub=A, b_ub=b, bounds=[(None, None)] * A.shape[1], method="highs")
    return res.status != 2


def _vertices(A: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """Vertices of the bounded cell {Aθ ≤ b}; None when it is (numerically) empty or the
    enumeration fails — callers then keep the exact residual test."""
    try:
        V = Polytope(A, b).vertices
    except Exception:  # noqa: BLE001 - any geometry failure only disables a simplification
        return None
    return V if len(V) else None


def _margin(b, a=None):
    return MARGIN * (1.0 + np.abs(b) + (0.0 if a is None else np.linalg.norm(a, axis=-1)))


def _key(a: np.ndarray, rhs: float) -> bytes:
    return np.asarray(a, dtype=float).tobytes() + np.float64(rhs).tobytes()


def _greedy_order(viol: np.ndarray) -> list[int]:
    """Row order for a conjunction: repeatedly the row that the most remaining points violate
    (``viol``: points × rows booleans); rows no point violates keep their order at the end."""
    remaining = np.ones(viol.shape[0], dtype=bool)
    order: list[int] = []
    left = list(range(viol.shape[1]))
    while left and remaining.any():
        counts = viol[remaining][:, left].sum(axis=0)
        if counts.max() == 0:
            break
        j = left.pop(int(np.argmax(counts)))
        order.append(j)
        remaining &= ~viol[:, j]
    return order + left


# ------------------------------------------------------------------------------------------
# certified-set decision tree
# ------------------------------------------------------------------------------------------


class _CertBuilder:
    """Builds one region's ``CertNode`` tree.

    Exact by construction: a piece leaves a cell only when a split row it owns puts the cell
    on the far side (symbolic) or when vertex bounds / an LP show it misses the cell with the
    margin; a row is dropped only when it is a split row the cell satisfies or when vertex
    bounds show the whole cell satisfies it with the margin. Splits are taken only where the
    sample says they lower the expected number of row tests (``MIN_GAIN`` per point).
    """

    def __init__(self, pieces: list[tuple[np.ndarray, np.ndarray]]):
        self.pieces = pieces  # (A, b + tol)
        self.norms = [np.linalg.norm(A, axis=1) for A, _ in pieces]
        self.keys = [[_key(A[j], b[j]) for j in range(len(b))] for A, b in pieces]
        self.nodes = 0
        self.lps = 0

    # -- exact pruning ---------------------------------------------------------------------
    def prune(self, cell_A, cell_b, alive, le, gt, use_lp: bool):
        """(alive', verdict) with verdict "true" | "false" | None."""
        V = _vertices(cell_A, cell_b)
        out = []
        for pid, und in alive:
            A, b = self.pieces[pid]
            keys = self.keys[pid]
            if any(keys[j] in gt for j in und):
                continue  # a split put the cell on the far side of one of its rows: exactly out
            und = [j for j in und if keys[j] not in le]
            if not und:
                return [], "true"  # every remaining row is a split the cell satisfies
            if V is not None:
                vals = V @ A[und].T
                mg = _margin(b[und], A[und])
                if np.any(vals.min(axis=0) > b[und] + mg):
                    continue  # one of its rows separates the whole cell
                implied = vals.max(axis=0) <= b[und] - mg
                if implied.all():
                    return [], "true"  # the cell lies in this piece
                if use_lp:
                    self.lps += 1
                    if not _feasible(np.vstack([cell_A, A[und]]), np.concatenate([cell_b, b[und] + mg])):
                        continue  # cell ∩ piece empty, even with the margin
                und = [j for j, imp in zip(und, implied) if not imp]
            out.append((pid, und))
        return out, (None if out else "false")

    # -- expected cost on the sample --------------------------------------------------------
    def ordered(self, alive, pts):
        """Residual order: the piece holding the most sample points first; rows greedy."""
        scored = []
        for pid, und in alive:
            A, b = self.pieces[pid]
            if len(pts):
                S = pts @ A[und].T <= b[und]
                inside = S.all(axis=1)
                order = _greedy_order(~S[~inside])
                scored.append((-int(inside.sum()), pid, [und[i] for i in order]))
            else:
                scored.append((0, pid, und))
        return [(pid, und) for _, pid, und in sorted(scored)]

    def cost(self, alive, pts) -> float:
        """Row tests the residual "any" test spends on the sample points (in its order)."""
        total = 0.0
        live = np.ones(len(pts), dtype=bool)
        for pid, und in alive:
            if not live.any():
                break
            A, b = self.pieces[pid]
            ok = pts[live] @ A[und].T <= b[und]  # (live points, rows)
            first_bad = np.where(ok.all(axis=1), len(und), np.argmin(ok, axis=1) + 1)
            total += float(np.minimum(first_bad, len(und)).sum())
            idx = np.flatnonzero(live)
            live[idx[ok.all(axis=1)]] = False
        return total

    def child(self, alive, key, side_le: bool):
        """Symbolic child of a split on the row ``key`` (no LPs)."""
        out = []
        for pid, und in alive:
            keys = self.keys[pid]
            has = [j for j in und if keys[j] == key]
            if has and not side_le:
                continue
            out.append((pid, [j for j in und if keys[j] != key] if has else und))
        return out

    # -- the tree --------------------------------------------------------------------------
    def build(self, cell_A, cell_b, alive, pts, le, gt, depth) -> CertNode:
        self.nodes += 1
        alive, verdict = self.prune(cell_A, cell_b, alive, le, gt, use_lp=depth == 0)
        if verdict is not None:
            return CertNode(verdict)
        alive = self.ordered(alive, pts)
        if len(alive) > 1 and depth < MAX_CERT_DEPTH and len(pts) >= MIN_SPLIT_POINTS:
            best = self._best_split(alive, pts)
            if best is not None:
                a, rhs, key = best
                go = pts @ a <= rhs
                left = self.build(np.vstack([cell_A, a]), np.append(cell_b, rhs), self.child(alive, key, True),
                                  pts[go], le | {key}, gt, depth + 1)
                right = self.build(np.vstack([cell_A, -a]), np.append(cell_b, -rhs), self.child(alive, key, False),
                                   pts[~go], le, gt | {key}, depth + 1)
                if left.kind == right.kind and left.kind in ("true", "false"):
                    return left
                return CertNode("split", a=a, rhs=rhs, left=left, right=right)
        return CertNode("any", pieces=[(self.pieces[pid][0][und], self.pieces[pid][1][und]) for pid, und in alive],
                        ids=[pid for pid, _ in alive])

    def _best_split(self, alive, pts):
        base = self.cost(alive, pts)
        cand: dict[bytes, tuple] = {}
        for pid, und in alive:
            A, b = self.pieces[pid]
            for j in und:
                cand.setdefault(self.keys[pid][j], (A[j], float(b[j])))
        best, best_cost = None, base - MIN_GAIN * len(pts)
        for key, (a, rhs) in cand.items():
            go = pts @ a <= rhs
            if go.all() or not go.any():
                continue
            c = len(pts) + self.cost(self.child(alive, key, True), pts[go]) + self.cost(self.child(alive, key, False), pts[~go])
            if c < best_cost:
                best, best_cost = (a, rhs, key), c
        return best


# ------------------------------------------------------------------------------------------
# the plan
# ------------------------------------------------------------------------------------------


def _certified_pieces(table: ExplicitTable) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[int] | None]:
    """The certified set's pieces (A, b) and, when every piece carries the controller region
    it lies in (recursive certificates), those regions (else None)."""
    sets = table.certificate.get("sets", [])
    pieces = [(np.asarray(s["A"], float).reshape(-1, table.n_params), np.asarray(s["b"], float).ravel()) for s in sets]
    owners = [int(s["region"]) for s in sets] if sets and all("region" in s for s in sets) else None
    return pieces, owners


def _facet_rows(A: np.ndarray, b: np.ndarray, Hr: np.ndarray, Kr: np.ndarray, theta_max: float) -> list[int]:
    """Rows of a piece that are implied by the region test up to ``FACET_EPS``: for a region
    row (h, k) with a·θ - b ≤ (h·θ - k) + ‖a - h‖₁·‖θ‖∞ - (b - k), the row holds wherever the
    region test holds when ‖a - h‖₁·θmax - (b - k) ≤ FACET_EPS (rows compared as unit vectors)."""
    out = []
    for j in range(len(b)):
        n = np.linalg.norm(A[j])
        a, bb = A[j] / n, b[j] / n
        slack = np.abs(Hr - a).sum(axis=1) * theta_max - (bb - Kr)
        if slack.min() <= FACET_EPS:
            out.append(j)
    return out


def _bounds(V: np.ndarray | None, p: int) -> tuple[np.ndarray, np.ndarray]:
    if V is None:
        return np.full(p, -np.inf), np.full(p, np.inf)
    return V.min(axis=0), V.max(axis=0)


def plan_table(table: ExplicitTable, location: str = "auto", *, sample_points: int = SAMPLE_POINTS,
               seed: int = 0) -> TablePlan:
    """Region tests, laws and certified-set trees for code generation (offline)."""
    if location not in LOCATIONS:
        raise ModelError(f"location must be one of {LOCATIONS}, got {location!r}")
    if location == "auto":
        location = "sequential" if table.n_regions <= SEQUENTIAL_MAX_REGIONS else "tree"
    tol = table.point_tol
    p = table.n_params
    cons = table.metadata.get("constraints") or {}
    u_lo = -np.inf if cons.get("u_min") is None else float(cons["u_min"])
    u_hi = np.inf if cons.get("u_max") is None else float(cons["u_max"])
    from rtctl.control.explicit.check import uniform_points

    pts = uniform_points(table.feasible_set, sample_points, np.random.default_rng(seed))
    _, first, _ = table.evaluate_batch(pts)
    raw, owners = _certified_pieces(table)
    pieces = [(A, b + tol) for A, b in raw]
    # per-region certificate: region r tests only its own pieces (as ExplicitTable.evaluate);
    # otherwise every piece whose bounding box meets the region's
    piece_boxes = None if owners is not None else [_bounds(_vertices(A, b), p) for A, b in pieces]
    builder = _CertBuilder(pieces)
    regions = []
    for r in range(table.n_regions):
        s, e = table.offsets[r], table.offsets[r + 1]
        Hr, Kr = np.array(table.H[s:e]), np.array(table.K[s:e]) + tol
        later = pts[first > r] if location == "sequential" else pts[first != r]
        order = _greedy_order(later @ Hr.T > Kr) if len(later) else list(range(len(Kr)))
        rc = RegionCode(Hr[order], Kr[order], np.array(table.F[r, : table.n_inputs, :]), np.array(table.G[r, : table.n_inputs]))
        if pieces:
            lo, hi = _bounds(_vertices(Hr, Kr), p)
            theta_max = float(np.max(np.abs(np.concatenate([lo, hi]))))
            alive = []
            for i, (A, b) in enumerate(pieces):
                if owners is not None:
                    if owners[i] != r:
                        continue
                elif np.any(piece_boxes[i][0] > hi + 1e-6) or np.any(piece_boxes[i][1] < lo - 1e-6):
                    continue
                facets = set(_facet_rows(A, b, Hr, Kr, theta_max))
                alive.append((i, [j for j in range(len(b)) if j not in facets]))
            rc.cert = builder.build(Hr, Kr, alive, pts[first == r], frozenset(), frozenset(), 0)
        regions.append(rc)
    tree = None
    if location == "tree":
        a = table.arrays
        tree = {k: np.array(a[k]) for k in ("tree_a", "tree_b", "tree_left", "tree_right", "tree_leaf_offsets", "tree_leaf_regions")}
    rank = _piece_rank(table, pieces, owners, seed) if pieces else None
    stats = {
        "location": location,
        "certified_pieces": len(pieces),
        "certified_rows_total": int(sum(len(b) for _, b in pieces)),
        "cert_tree_depth": [rc.cert.depth() for rc in regions],
        "cert_tree_nodes": [rc.cert.n_nodes() for rc in regions],
        "cert_nodes_built": builder.nodes,
        "lps": builder.lps,
        "per_region_certificate": owners is not None,
    }
    return TablePlan(table.content_sha256, p, table.n_inputs, table.parameter_names, location, regions,
                     u_lo, u_hi, tree, stats, rank)


RANK_POINTS = 20000


def _piece_rank(table: ExplicitTable, pieces, owners, seed: int) -> np.ndarray:
    """Rank of every certified piece by the share of X_F it answers for: the number of
    uniform points of X_F (``RANK_POINTS``) located in its region (own pieces) or anywhere
    (union certificates) that it contains; ties: fewer rows first. A size-limited generated
    module carries the certified-set code of the best-ranked pieces and asks the table for
    the rest, so this order decides only its speed, never its answer."""
    from rtctl.control.explicit.check import uniform_points

    pts = uniform_points(table.feasible_set, RANK_POINTS, np.random.default_rng(seed + 1))
    _, reg, _ = table.evaluate_batch(pts)
    mass = np.zeros(len(pieces))
    for i, (A, b) in enumerate(pieces):
        X = pts[reg == owners[i]] if owners is not None else pts[reg >= 0]
        if len(X):
            mass[i] = float(np.sum(np.all(X @ A.T <= b, axis=1)))
    order = sorted(range(len(pieces)), key=lambda i: (-mass[i], len(pieces[i][1]), i))
    rank = np.empty(len(pieces), dtype=np.int64)
    rank[order] = np.arange(len(pieces))
    return rank
