"""Explicit MPC tables: the PWA law U*(θ) = F_r θ + G_r on θ ∈ P_r (eq. 3.19–3.20) as a file.

File format (one ``.npz``, loaded with ``allow_pickle=False``):

* arrays — ``H, K, offsets``: all region H-reps stacked (region r owns rows
  offsets[r]:offsets[r+1], unit-norm rows), ``F`` (R, n_U, p), ``G`` (R, n_U), the optimal
  cost ``cost_Q, cost_q, cost_r`` (J*(θ) = θ'Qθ + q'θ + r), active sets
  (``active``, ``active_offsets``), the feasible set X_F and the parameter set Θ
  (``xf_A, xf_b, theta_A, theta_b``) and the search tree (``tree_*``);
* ``__metadata__`` — UTF-8 JSON: model polynomials, realisation kind, parameter names,
  horizons, penalty, λ, constraints, mp-QP statistics, the certificate (kind, verdict, reason
  and the certified set as a union of H-reps, filled by the certification code via
  :meth:`ExplicitTable.with_certificate`) and ``content_sha256``, the SHA-256 of the arrays
  and the canonical metadata, checked on load.

The table is built by :mod:`rtctl.control.explicit.build` (the mp-QP); this module only reads,
checks and evaluates it, so a real-time task that loads a table imports no mp-QP code.

Online evaluation (real-time part, no allocation beyond a few small temporaries): point
location either by one matrix product over all stacked rows plus a per-region max reduction
(``method="vector"``) or by descending a binary space partition tree built offline over the
region hyperplanes (``method="tree"``), then the affine law. A parameter outside X_F (beyond
``point_tol``) is reported as infeasible — the table never extrapolates — and every result
says whether θ lies inside the certified set.

Certified-set answer: for a certificate whose pieces carry the controller region they lie in
(the recursive certificate, algorithm 6: piece P ⊂ R_r with the closed loop of region r's law
proved to map P into the certified set), ``evaluate`` answers "θ lies in a piece of the
region whose law is applied" — the located region's own pieces. That is the statement the
certificate proves; it differs from the plain union test only for θ within ``point_tol`` of
a region facet that lies in a neighbour's piece, where it answers "not certified"
(conservative: never certified where the union test says no). Without regions on the pieces
(persistent certificates) the answer is the union test. ``in_certified(θ)`` is always the
union test.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
from typing import NamedTuple

import numpy as np

from rtctl.errors import ModelError, RtctlError
from rtctl.geometry.polytope import Polytope

FORMAT = "rtctl-explicit-table"
VERSION = 1
_META_KEY = "__metadata__"
_ARRAY_KEYS = (
    "H", "K", "offsets", "F", "G", "cost_Q", "cost_q", "cost_r", "active", "active_offsets",
    "xf_A", "xf_b", "theta_A", "theta_b",
    "tree_a", "tree_b", "tree_left", "tree_right", "tree_leaf_offsets", "tree_leaf_regions",
)
CERTIFICATE_KINDS = ("none", "persistent", "recursive", "robust_persistent", "robust_recursive")


class TableFileError(RtctlError, ValueError):
    """A table file cannot be used (unreadable, wrong format, missing arrays). Names the file."""

    def __init__(self, message: str, *, file: str | None = None):
        self.file = file
        super().__init__(f"table file {file}: {message}" if file else message)


class TableHashMismatch(TableFileError):
    """The content hash stored in a table file does not match its content."""


class TableResult(NamedTuple):
    u: np.ndarray  # first input move(s) u(t), NaN when outside X_F
    region: int  # critical region index, -1 when outside X_F
    inside_certified: bool  # θ lies in the certified set


def _jsonable(x):
    """Convert numpy scalars/arrays inside ``x`` to plain JSON values."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        x = float(x)
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _canonical_json(meta: dict) -> bytes:
    body = {k: v for k, v in meta.items() if k != "content_sha256"}
    return json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False, ensure_ascii=True).encode()


def content_hash(arrays: dict, meta: dict) -> str:
    """SHA-256 over the arrays (name, dtype, shape, bytes, in name order) and the canonical metadata."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode() + b"\0" + a.dtype.str.encode() + b"\0" + repr(a.shape).encode() + b"\0")
        h.update(a.tobytes())
    h.update(b"\0meta\0" + _canonical_json(meta))
    return h.hexdigest()


# ------------------------------------------------------------------------------------------
# the table
# ------------------------------------------------------------------------------------------


class ExplicitTable:
    """An explicit PWA control law with provenance (immutable; see the module docstring).

    ``evaluate``/``evaluate_batch``/``locate`` are real-time safe (no I/O, no solver);
    construction, ``save`` and ``load`` are not.
    """

    def __init__(self, arrays: dict, metadata: dict, *, file: str | None = None):
        missing = [k for k in _ARRAY_KEYS if k not in arrays]
        if missing:
            raise TableFileError(f"missing arrays {missing}", file=file)
        self._arr = {k: np.ascontiguousarray(arrays[k]) for k in _ARRAY_KEYS}
        for a in self._arr.values():
            a.flags.writeable = False
        meta = _jsonable(metadata)
        if meta.get("format") != FORMAT:
            raise TableFileError(f"not an rtctl explicit table (format {meta.get('format')!r})", file=file)
        if meta.get("version") != VERSION:
            raise TableFileError(f"unsupported table version {meta.get('version')!r} (this build reads {VERSION})", file=file)
        digest = content_hash(self._arr, meta)
        stored = meta.get("content_sha256")
        if stored is not None and stored != digest:
            raise TableHashMismatch(
                f"content hash mismatch: the file says sha256 {stored} but its content hashes to {digest}; "
                "the table was modified or corrupted — recompile it",
                file=file,
            )
        meta["content_sha256"] = digest
        self._meta = meta
        a = self._arr
        self.H, self.K, self.offsets = a["H"], a["K"], a["offsets"]
        self.F, self.G = a["F"], a["G"]
        self.n_regions = int(self.F.shape[0])
        self.n_params = int(self.H.shape[1])
        self.n_inputs = int(meta.get("n_inputs", 1))
        self.point_tol = float(meta.get("point_tol", 1e-8))
        self._starts = self.offsets[:-1]
        self._F0 = np.ascontiguousarray(self.F[:, : self.n_inputs, :])
        self._G0 = np.ascontiguousarray(self.G[:, : self.n_inputs])
        cert = meta.get("certificate", {})
        sets = cert.get("sets", [])
        self._creg = None
        if sets:
            self._cA = np.vstack([np.asarray(s["A"], dtype=float).reshape(-1, self.n_params) for s in sets])
            self._cb = np.concatenate([np.asarray(s["b"], dtype=float).ravel() for s in sets])
            counts = [len(np.asarray(s["b"]).ravel()) for s in sets]
            self._coff = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
            if all("region" in s for s in sets):
                # pieces of a recursive certificate lie in the controller region they came
                # from: the online check tests the pieces of the located region
                self._creg = []
                for r in range(self.n_regions):
                    idx = [i for i, s in enumerate(sets) if int(s["region"]) == r]
                    if not idx:
                        self._creg.append(None)
                        continue
                    rows = np.concatenate([np.arange(self._coff[i], self._coff[i + 1]) for i in idx])
                    starts = np.concatenate([[0], np.cumsum([self._coff[i + 1] - self._coff[i] for i in idx])[:-1]])
                    self._creg.append((np.ascontiguousarray(self._cA[rows]), np.ascontiguousarray(self._cb[rows]),
                                       starts.astype(np.intp)))
        else:
            self._cA = None
        self._nan_u = np.full(self.n_inputs, np.nan)
        # point location accepts θ within point_tol of a region, where the affine law may
        # overshoot the input box by ~1e-7: clip to the box the table was compiled with
        cons = self._meta.get("constraints") or {}
        self._u_lo = -np.inf if cons.get("u_min") is None else float(cons["u_min"])
        self._u_hi = np.inf if cons.get("u_max") is None else float(cons["u_max"])
        self._prepare_tree()

    # -- provenance -----------------------------------------------------------------------
    @property
    def metadata(self) -> dict:
        return json.loads(json.dumps(self._meta))

    @property
    def arrays(self) -> dict:
        return dict(self._arr)

    @property
    def content_sha256(self) -> str:
        return self._meta["content_sha256"]

    @property
    def parameter_names(self) -> list[str]:
        return list(self._meta.get("parameters", [f"theta{i}" for i in range(self.n_params)]))

    @property
    def certificate(self) -> dict:
        return json.loads(json.dumps(self._meta.get("certificate", {})))

    @property
    def feasible_set(self) -> Polytope:
        return Polytope(self._arr["xf_A"], self._arr["xf_b"])

    @property
    def parameter_set(self) -> Polytope:
        return Polytope(self._arr["theta_A"], self._arr["theta_b"])

    def region(self, r: int) -> Polytope:
        s, e = self.offsets[r], self.offsets[r + 1]
        return Polytope(self.H[s:e], self.K[s:e])

    def active_set(self, r: int) -> tuple[int, ...]:
        ao = self._arr["active_offsets"]
        return tuple(int(i) for i in self._arr["active"][ao[r] : ao[r + 1]])

    def layout(self):
        """The θ layout (:class:`rtctl.control.linear.ssmpc.ParamLayout`) of an EPSAC table."""
        from rtctl.control.linear.ssmpc import ParamLayout

        lay = self._meta.get("layout")
        if not lay:
            raise ModelError("this table has no parameter layout (it was not built from an EPSAC problem)")
        return ParamLayout(lay["n_states"], tuple(self._meta["parameters"]), lay["u_prev_index"], lay["u_prev_extra"], lay["setpoint_index"])

    def theta(self, x, w: float | None = None, u_prev: float | None = None) -> np.ndarray:
        """θ from the state (and set-point / u(t-1) when they are parameters)."""
        return self.layout().theta(x, w=w, u_prev=u_prev)

    def condensed_qp(self):
        """Rebuild the online QP (ssmpc.CondensedQP) this table was compiled from, using only
        the provenance in the metadata — the reference an online solver or a benchmark uses."""
        from rtctl.control.linear.epsac import Constraints, EPSACConfig, Horizons
        from rtctl.control.linear.ssmpc import StateConstraints, condense
        from rtctl.control.models.iomodel import IOModel
        from rtctl.control.models.realisation import realise

        m = self._meta
        try:
            mod = m["model"]
            model = IOModel(A=mod["A"], B=mod["B"], C=mod["C"], D=mod["D"], delay=mod["delay"], Ts_s=mod["Ts_s"],
                            u_unit=mod.get("u_unit", "1"), y_unit=mod.get("y_unit", "1"))
            hz = m["horizons"]
            cfg = EPSACConfig(horizons=Horizons(hz["N1"], hz["N2"], hz["Nu"]), penalty=m["penalty"], lam=m["lam"],
                              ref_alpha=m["ref_alpha"], constraints=Constraints(**m["constraints"]))
            sc = m["state_constraints"]
            sc = None if sc is None else StateConstraints(np.array(sc["H"], float).reshape(-1, len(m["realisation"]["state_names"])), sc["h"], sc["k_min"])
            real = realise(model, disturbance=m["realisation"]["disturbance"])
            sp = None if m["setpoint"] == "parameter" else float(m["setpoint"])
        except KeyError as exc:
            raise ModelError(f"table metadata lacks {exc} needed to rebuild its QP") from None
        return condense(real, cfg, setpoint=sp, state_constraints=sc)

    def with_certificate(self, kind: str, certified: bool, reason: str, sets: list = (), details: dict | None = None,
                         regions: list[int] | None = None) -> "ExplicitTable":
        """A copy with the certificate filled in (the certification code calls this).

        ``sets``: the certified set as a union of polytopes (``Polytope`` or (A, b) pairs).
        ``regions``: for each set, the controller region that contains it (a recursive
        certificate's pieces carry it); the online check then tests only the located
        region's pieces (see the module docstring).
        """
        if regions is not None and len(regions) != len(sets):
            raise ModelError(f"regions has {len(regions)} entries for {len(sets)} certified sets")
        if kind not in CERTIFICATE_KINDS:
            raise ModelError(f"certificate kind must be one of {CERTIFICATE_KINDS}, got {kind!r}")
        out = []
        for s in sets:
            A, b = (s.A, s.b) if isinstance(s, Polytope) else (np.asarray(s[0], float), np.asarray(s[1], float))
            if isinstance(s, Polytope) and len(s.be):
                raise ModelError("a certified set must be full-dimensional (it has equality constraints)")
            A = np.atleast_2d(A)
            if A.shape[1] != self.n_params:
                raise ModelError(f"certified set has {A.shape[1]} columns, the table has {self.n_params} parameters")
            out.append({"A": A.tolist(), "b": np.ravel(b).tolist()})
            if regions is not None:
                r = int(regions[len(out) - 1])
                if not 0 <= r < self.n_regions:
                    raise ModelError(f"certified set {len(out) - 1}: region {r} is not a region of the table")
                out[-1]["region"] = r
        meta = self.metadata
        meta["certificate"] = {
            "kind": kind, "certified": bool(certified), "reason": str(reason), "sets": out,
            "details": _jsonable(details or {}),
        }
        meta.pop("content_sha256", None)
        return ExplicitTable(self._arr, meta)

    # -- online evaluation (real-time safe) ----------------------------------------------------
    def _prepare_tree(self) -> None:
        """Per-node Python values and per-leaf stacked H-reps, so a query is a short loop of
        small dot products plus one matrix product at the leaf."""
        a = self._arr
        self._t_a = [row for row in a["tree_a"]]
        self._t_b = a["tree_b"].tolist()
        self._t_left = a["tree_left"].tolist()
        self._t_right = a["tree_right"].tolist()
        lo_hi = a["tree_leaf_offsets"]
        self._t_leaf = []
        for leaf in range(len(lo_hi) - 1):
            regs = a["tree_leaf_regions"][lo_hi[leaf] : lo_hi[leaf + 1]]
            if len(regs) == 0:
                self._t_leaf.append(None)
                continue
            rows = [np.arange(self.offsets[r], self.offsets[r + 1]) for r in regs]
            starts = np.concatenate([[0], np.cumsum([len(x) for x in rows])[:-1]]).astype(np.intp)
            idx = np.concatenate(rows)
            self._t_leaf.append((np.ascontiguousarray(self.H[idx]), np.ascontiguousarray(self.K[idx]), starts, regs.copy()))

    def _vector(self, th: np.ndarray) -> int:
        s = self.H @ th
        s -= self.K
        worst = np.maximum.reduceat(s, self._starts)
        i = int(np.argmax(worst <= self.point_tol))
        return i if worst[i] <= self.point_tol else -1

    def _tree(self, th: np.ndarray) -> int:
        node = 0
        a, b, left, right = self._t_a, self._t_b, self._t_left, self._t_right
        while node >= 0:
            node = left[node] if a[node] @ th <= b[node] else right[node]
        leaf = self._t_leaf[-node - 1]
        if leaf is None:
            return -1
        H, K, starts, regs = leaf
        s = H @ th
        s -= K
        worst = np.maximum.reduceat(s, starts)
        i = int(np.argmax(worst <= self.point_tol))
        return int(regs[i]) if worst[i] <= self.point_tol else -1

    def _theta(self, theta) -> np.ndarray:
        th = np.asarray(theta, dtype=float).ravel()
        if th.shape[0] != self.n_params:
            raise ModelError(f"θ has {th.shape[0]} entries, the table has {self.n_params} ({', '.join(self.parameter_names)})")
        return th

    def _locate(self, th: np.ndarray, method: str) -> int:
        if not np.isfinite(th).all():
            return -1
        if method == "vector":
            return self._vector(th)
        if method == "tree":
            return self._tree(th)
        raise ModelError(f"point-location method must be 'vector' or 'tree', got {method!r}")

    def locate(self, theta, method: str = "vector") -> int:
        """Index of the region containing θ, -1 outside X_F (or for non-finite θ)."""
        return self._locate(self._theta(theta), method)

    def _certified(self, th: np.ndarray, region: int = -1) -> bool:
        if self._cA is None:
            return False
        if self._creg is not None and region >= 0:
            own = self._creg[region]
            if own is None:
                return False
            A, b, starts = own
            s = A @ th
            s -= b
            return bool((np.maximum.reduceat(s, starts) <= self.point_tol).any())
        s = self._cA @ th
        s -= self._cb
        return bool((np.maximum.reduceat(s, self._coff[:-1]) <= self.point_tol).any())

    def in_certified(self, theta) -> bool:
        """Whether θ lies in the certified set (False when nothing is certified)."""
        th = self._theta(theta)
        return bool(np.isfinite(th).all()) and self._certified(th)

    def certified_in_region(self, theta, region: int) -> bool:
        """The certified-set answer of ``evaluate`` for θ located in ``region`` (its own
        pieces for a per-region certificate, else the union test). Real-time safe; the
        generated Python calls it for pieces it does not carry as code."""
        th = self._theta(theta)
        return region >= 0 and bool(np.isfinite(th).all()) and self._certified(th, region)

    @property
    def per_region_certificate(self) -> bool:
        """Every certified piece carries the controller region it lies in."""
        return self._creg is not None

    def evaluate(self, theta, method: str = "vector") -> TableResult:
        """u(t) = F_r θ + G_r for the region r containing θ; outside X_F: (NaN, -1, False)."""
        th = self._theta(theta)
        r = self._locate(th, method)
        if r < 0:
            return TableResult(self._nan_u.copy(), -1, False)
        u = np.clip(self._F0[r] @ th + self._G0[r], self._u_lo, self._u_hi)
        return TableResult(u, r, self._certified(th, r))

    def evaluate_sequence(self, theta, method: str = "vector") -> tuple[np.ndarray, int]:
        """The whole optimal sequence U*(θ) (n_U,) and the region; NaN/-1 outside X_F."""
        r = self.locate(theta, method)
        if r < 0:
            return np.full(self.F.shape[1], np.nan), -1
        th = np.asarray(theta, dtype=float).ravel()
        return self.F[r] @ th + self.G[r], r

    def cost(self, theta, method: str = "vector") -> float:
        """Optimal cost J*(θ) (NaN outside X_F)."""
        r = self.locate(theta, method)
        if r < 0:
            return float("nan")
        th = np.asarray(theta, dtype=float).ravel()
        a = self._arr
        return float(th @ a["cost_Q"][r] @ th + a["cost_q"][r] @ th + a["cost_r"][r])

    def evaluate_batch(self, Theta, method: str = "vector", chunk: int = 4096) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised evaluation of many θ (k, p): (u (k, n_inputs), region (k,), inside_certified (k,))."""
        T = np.atleast_2d(np.asarray(Theta, dtype=float))
        if T.shape[1] != self.n_params:
            raise ModelError(f"θ rows have {T.shape[1]} entries, the table has {self.n_params}")
        k = T.shape[0]
        reg = np.full(k, -1, dtype=np.int64)
        if method == "vector":
            for s in range(0, k, chunk):
                blk = T[s : s + chunk]
                S = blk @ self.H.T - self.K
                worst = np.maximum.reduceat(S, self._starts, axis=1)
                ok = worst <= self.point_tol
                any_ok = ok.any(axis=1) & np.all(np.isfinite(blk), axis=1)
                reg[s : s + chunk] = np.where(any_ok, np.argmax(ok, axis=1), -1)
        elif method == "tree":
            for i in range(k):
                reg[i] = self.locate(T[i], "tree")
        else:
            raise ModelError(f"point-location method must be 'vector' or 'tree', got {method!r}")
        u = np.full((k, self.n_inputs), np.nan)
        inside = reg >= 0
        if inside.any():
            r = reg[inside]
            u[inside] = np.clip(np.einsum("kij,kj->ki", self._F0[r], T[inside]) + self._G0[r], self._u_lo, self._u_hi)
        cert = np.zeros(k, dtype=bool)
        if self._cA is not None and self._creg is not None:
            for r in np.unique(reg[inside]):
                own = self._creg[r]
                if own is None:
                    continue
                A, b, starts = own
                sel = reg == r
                S = T[sel] @ A.T - b
                cert[sel] = np.any(np.maximum.reduceat(S, starts, axis=1) <= self.point_tol, axis=1)
        elif self._cA is not None and inside.any():
            S = T[inside] @ self._cA.T - self._cb
            cert[inside] = np.any(np.maximum.reduceat(S, self._coff[:-1], axis=1) <= self.point_tol, axis=1)
        return u, reg, cert

    # -- files ----------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        """Write the table to ``path`` exactly (no suffix is added)."""
        meta = self._meta
        buf = io.BytesIO()
        payload = dict(self._arr)
        payload[_META_KEY] = np.frombuffer(json.dumps(meta, sort_keys=True, allow_nan=False).encode(), dtype=np.uint8)
        np.savez(buf, **payload)
        tmp = f"{os.fspath(path)}.tmp"
        with open(tmp, "wb") as fh:
            fh.write(buf.getvalue())
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ExplicitTable":
        """Read and verify a table file (hash checked; ``TableHashMismatch`` names the file)."""
        name = os.fspath(path)
        try:
            with np.load(name, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise
        except (OSError, ValueError) as exc:
            raise TableFileError(f"cannot read as an npz table: {exc}", file=name) from None
        if _META_KEY not in arrays:
            raise TableFileError("no metadata (not an rtctl explicit table)", file=name)
        try:
            meta = json.loads(arrays.pop(_META_KEY).tobytes().decode())
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise TableFileError(f"metadata is not valid JSON: {exc}", file=name) from None
        if "content_sha256" not in meta:
            raise TableFileError("metadata has no content_sha256", file=name)
        return cls(arrays, meta, file=name)
