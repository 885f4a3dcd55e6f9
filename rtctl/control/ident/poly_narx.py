"""Polynomial NARX models fitted by Levenberg–Marquardt (thesis section 5.7.3, eq. 5.35).

The model (one step of the sampling time ``Ts_s``)::

    y(k+1) = Σ_t θ_t m_t(v(k)),    v(k) = [y(k), .., y(k−n_y+1), ũ(k), .., ũ(k−n_u+1)]

with ũ = (u − u_center)/u_scale and m_t all monomials of v of total degree 0..``degree``
(the constant first, then degree 1 in the order of v, then 2, ...). Polynomial in the state
and the input like the thesis's polynomial nonlinear state-space model (5.35), whose
monomial vector holds powers 2..4 of states and input; here the state is the shift register
of remark 5.1.1, so it has a physical meaning (past slips and currents) and can be set from
measurements when a controller starts.

Fitting (:func:`fit_poly_narx`), as the thesis does: a linear ARX model by least squares
(equation error) is the initial guess; the full polynomial model is then fitted to the
**simulation** error over all training records with ``scipy.optimize.least_squares``
(method "lm") and an analytic Jacobian (sensitivity recursion). :meth:`PolyNARX.nepsac_model`
gives the model as a NEPSAC prediction model (:func:`rtctl.control.models.nonlinear_model.narx_model`,
vectorised over batches).
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from rtctl.control.models.nonlinear_model import DiscreteModel, narx_model
from rtctl.errors import ModelError

__all__ = ["monomial_exponents", "slip_dependent_exponents", "PolyNARX", "Record", "fit_linear_arx", "fit_poly_narx", "FitReport", "simulate_record"]


def monomial_exponents(n_vars: int, degree: int) -> np.ndarray:
    """Exponent rows of every monomial of ``n_vars`` variables with total degree 0..degree."""
    if int(n_vars) != n_vars or n_vars < 1 or int(degree) != degree or degree < 1:
        raise ModelError(f"need n_vars >= 1 and degree >= 1, got {n_vars}, {degree}")
    rows = [np.zeros(n_vars, dtype=int)]
    for d in range(1, degree + 1):
        for combo in itertools.combinations_with_replacement(range(n_vars), d):
            e = np.zeros(n_vars, dtype=int)
            for i in combo:
                e[i] += 1
            rows.append(e)
    return np.array(rows, dtype=int)


def _factor_index(E: np.ndarray) -> np.ndarray:
    """Monomials as index tuples into [1, v_0, .., v_{n-1}] (0 = the constant 1), padded to the degree."""
    d = max(1, int(E.sum(axis=1).max()))
    idx = np.zeros((E.shape[0], d), dtype=int)
    for t, e in enumerate(E):
        f = [i + 1 for i in range(e.size) for _ in range(int(e[i]))]
        idx[t, : len(f)] = f
    return idx


def slip_dependent_exponents(n_y: int, n_u: int, degree: int) -> np.ndarray:
    """Monomials y(k)^a · w with w ∈ {1, y(k−1).., ũ(k)..} (linear), a = 0..degree, total ≤ degree.

    An ARX model whose coefficients are polynomials in the current output y(k): for the slip,
    the friction coefficient μ(slip) scaling the pressure's effect. Same ordering rule as
    :func:`monomial_exponents` (constant, then by total degree); the affine terms come first.
    """
    full = monomial_exponents(n_y + n_u, degree)
    keep = [e for e in full if int(e[1:].sum()) <= 1]
    return np.array(keep, dtype=int)


def _monomials_idx(idx: np.ndarray, V: np.ndarray) -> np.ndarray:
    """m_t(V) for index tuples (T, d) and variables V (n, B) -> (T, B)."""
    V1 = np.vstack([np.ones((1, V.shape[1])), V])
    out = V1[idx[:, 0]].copy()
    for p in range(1, idx.shape[1]):
        out *= V1[idx[:, p]]
    return out


def _dmonomials_idx(idx: np.ndarray, V: np.ndarray, var: int) -> np.ndarray:
    """∂m_t/∂v_var for index tuples (T, d) and one column V (n, 1) -> (T,)."""
    V1 = np.concatenate([[1.0], V[:, 0]])
    T, d = idx.shape
    out = np.zeros(T)
    f = V1[idx]  # (T, d)
    for p in range(d):
        hit = idx[:, p] == var + 1
        if np.any(hit):
            prod = np.ones(T)
            for q in range(d):
                if q != p:
                    prod *= f[:, q]
            out += np.where(hit, prod, 0.0)
    return out


def _monomials(E: np.ndarray, V: np.ndarray) -> np.ndarray:
    """m_t(V) for exponent rows E (T, n) and variables V (n, B) -> (T, B)."""
    return _monomials_idx(_factor_index(E), V)


@dataclass(frozen=True)
class Record:
    """One experiment: u[k] applied over [k, k+1), y[k] measured at sample k."""

    u: np.ndarray
    y: np.ndarray
    name: str = ""

    def __post_init__(self):
        u = np.asarray(self.u, dtype=float).ravel()
        y = np.asarray(self.y, dtype=float).ravel()
        if u.shape != y.shape:
            raise ModelError(f"record {self.name!r}: u and y lengths differ ({u.size}, {y.size})")
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
            raise ModelError(f"record {self.name!r}: non-finite samples")
        object.__setattr__(self, "u", u)
        object.__setattr__(self, "y", y)


@dataclass(frozen=True, eq=False)
class PolyNARX:
    """y(k+1) = θᵀ m(v(k)) (module docstring). Immutable; (de)serialised by to_json/from_json."""

    n_y: int
    n_u: int
    Ts_s: float
    u_center: float
    u_scale: float
    exponents: np.ndarray  # (T, n_y + n_u)
    theta: np.ndarray  # (T,)
    u_unit: str = "1"
    y_unit: str = "1"
    meta: dict = field(default_factory=dict)  # validity range, fit figures, provenance

    def __post_init__(self):
        E = np.asarray(self.exponents, dtype=int)
        th = np.asarray(self.theta, dtype=float).ravel()
        if E.ndim != 2 or E.shape[1] != self.n_y + self.n_u:
            raise ModelError(f"exponents must have n_y + n_u = {self.n_y + self.n_u} columns, got {E.shape}")
        if th.size != E.shape[0]:
            raise ModelError(f"theta has {th.size} entries for {E.shape[0]} monomials")
        if not np.all(np.isfinite(th)):
            raise ModelError("theta must be finite")
        if np.any(E < 0):
            raise ModelError("exponents must be >= 0")
        if not (self.Ts_s > 0 and self.u_scale > 0 and math.isfinite(self.u_center)):
            raise ModelError("Ts_s and u_scale must be > 0, u_center finite")
        object.__setattr__(self, "exponents", E)
        object.__setattr__(self, "theta", th)
        object.__setattr__(self, "_idx", _factor_index(E))

    # -- evaluation ---------------------------------------------------------------------------
    @property
    def n_terms(self) -> int:
        return int(self.exponents.shape[0])

    def _v(self, y_lags: np.ndarray, u_lags: np.ndarray) -> np.ndarray:
        return np.vstack([y_lags, (u_lags - self.u_center) / self.u_scale])

    def predict_next(self, y_lags, u_lags) -> np.ndarray:
        """y(k+1) from y_lags (n_y, B) = [y(k)..] and u_lags (n_u, B) = [u(k)..] (or 1-D)."""
        Y = np.asarray(y_lags, dtype=float)
        U = np.asarray(u_lags, dtype=float)
        one = Y.ndim == 1
        Y2 = Y.reshape(self.n_y, -1)
        U2 = U.reshape(self.n_u, -1)
        out = self.theta @ _monomials_idx(self._idx, self._v(Y2, U2))
        return out[0] if one else out

    def simulate(self, y_init, u_past, U) -> np.ndarray:
        """Free run: y_init = [y(k0), .., y(k0−n_y+1)], u_past = [u(k0−1), .., u(k0−n_u+1)],
        U = u(k0), u(k0+1), ..; returns y(k0+1), y(k0+2), .."""
        y = list(np.asarray(y_init, dtype=float).ravel())
        up = list(np.asarray(u_past, dtype=float).ravel())
        if len(y) != self.n_y or len(up) != self.n_u - 1:
            raise ModelError(f"need {self.n_y} initial outputs and {self.n_u - 1} past inputs")
        out = np.empty(len(U))
        for k, u in enumerate(np.asarray(U, dtype=float)):
            ul = [u] + up
            yn = float(self.predict_next(np.array(y), np.array(ul)))
            out[k] = yn
            y = [yn] + y[:-1]
            up = ul[:-1] if self.n_u > 1 else []
        return out

    def nepsac_model(self, *, y0: float = 1.0, u0: float | None = None, name: str = "slip_narx") -> DiscreteModel:
        """The model as a NEPSAC prediction model (state [y(t)..y(t−n_y+1), u(t−1)..u(t−n_u+1)])."""
        u0 = self.u_center if u0 is None else float(u0)
        return narx_model(
            _fy, self.n_y, self.n_u, self.Ts_s, y0=float(y0), u0=u0, params=self, vectorized=True,
            u_unit=self.u_unit, y_unit=self.y_unit, name=name,
        )

    # -- files --------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "kind": "polynomial_narx", "n_y": self.n_y, "n_u": self.n_u, "Ts_s": self.Ts_s,
            "u_center": self.u_center, "u_scale": self.u_scale, "u_unit": self.u_unit, "y_unit": self.y_unit,
            "equation": "y(k+1) = sum_t theta[t] * prod_i v_i(k)^exponents[t][i], "
                        "v = [y(k)..y(k-n_y+1), (u(k)-u_center)/u_scale .. (u(k-n_u+1)-u_center)/u_scale]",
            "exponents": self.exponents.tolist(), "theta": [float(v) for v in self.theta], "meta": self.meta,
        }

    def to_json(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def from_dict(cls, d: dict, *, where: str = "slip model") -> "PolyNARX":
        keys = {"kind", "n_y", "n_u", "Ts_s", "u_center", "u_scale", "u_unit", "y_unit", "equation", "exponents", "theta", "meta"}
        unknown = sorted(set(d) - keys)
        if unknown:
            raise ModelError(f"{where}: unknown key '{unknown[0]}'")
        if d.get("kind") != "polynomial_narx":
            raise ModelError(f"{where}: kind must be 'polynomial_narx', got {d.get('kind')!r}")
        try:
            return cls(
                n_y=int(d["n_y"]), n_u=int(d["n_u"]), Ts_s=float(d["Ts_s"]), u_center=float(d["u_center"]),
                u_scale=float(d["u_scale"]), exponents=np.array(d["exponents"], dtype=int),
                theta=np.array(d["theta"], dtype=float), u_unit=str(d.get("u_unit", "1")),
                y_unit=str(d.get("y_unit", "1")), meta=dict(d.get("meta", {})),
            )
        except KeyError as exc:
            raise ModelError(f"{where}: missing key {exc.args[0]!r}") from None

    @classmethod
    def from_json(cls, path: str | Path) -> "PolyNARX":
        path = Path(path)
        if not path.is_file():
            raise ModelError(f"slip model file {path} not found")
        try:
            d = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ModelError(f"slip model file {path}: not valid JSON ({exc})") from None
        return cls.from_dict(d, where=f"slip model file {path}")


def _fy(y_lags, u_lags, model: PolyNARX):
    return model.predict_next(y_lags, u_lags)


# -- fitting ------------------------------------------------------------------------------------
def _start(n_y: int, n_u: int) -> int:
    return max(n_y, n_u) - 1


def _regression(records: Sequence[Record], E, n_y, n_u, uc, us):
    rows, target = [], []
    k0 = _start(n_y, n_u)
    for r in records:
        N = r.y.size
        ks = np.arange(k0, N - 1)
        if ks.size == 0:
            continue
        Y = np.vstack([r.y[ks - i] for i in range(n_y)])
        U = np.vstack([(r.u[ks - j] - uc) / us for j in range(n_u)])
        rows.append(_monomials(E, np.vstack([Y, U])).T)
        target.append(r.y[ks + 1])
    if not rows:
        raise ModelError("no record is long enough for the model's lags")
    return np.vstack(rows), np.concatenate(target)


def fit_linear_arx(records, n_y: int, n_u: int, *, u_center: float, u_scale: float) -> np.ndarray:
    """Affine ARX y(k+1) = c + Σ a_i y(k−i) + Σ b_j ũ(k−j) by least squares: [c, a.., b..]."""
    E = monomial_exponents(n_y + n_u, 1)
    Phi, t = _regression(records, E, n_y, n_u, u_center, u_scale)
    theta, *_ = np.linalg.lstsq(Phi, t, rcond=None)
    return theta


def simulate_record(model: PolyNARX, r: Record) -> np.ndarray:
    """Free-run prediction of r.y[k0+1:] from the measured initial lags and the inputs."""
    k0 = _start(model.n_y, model.n_u)
    y_init = r.y[k0 - np.arange(model.n_y)]
    u_past = r.u[k0 - 1 - np.arange(model.n_u - 1)] if model.n_u > 1 else np.zeros(0)
    return model.simulate(y_init, u_past, r.u[k0 : r.y.size - 1])


def _sim_with_sensitivity(idx, theta, n_y, n_u, uc, us, r: Record):
    """Simulated outputs and d y_hat / d theta for one record (sensitivity recursion)."""
    T = idx.shape[0]
    k0 = _start(n_y, n_u)
    N = r.y.size
    steps = N - 1 - k0
    y = list(r.y[k0 - np.arange(n_y)])
    S = [np.zeros(T) for _ in range(n_y)]  # sensitivities of the y lags
    yh = np.empty(steps)
    J = np.empty((steps, T))
    ut = (r.u - uc) / us
    for s in range(steps):
        k = k0 + s
        v = np.array(y + [ut[k - j] for j in range(n_u)])[:, None]
        m = _monomials_idx(idx, v)[:, 0]
        yn = float(theta @ m)
        sens = m.copy()
        for i in range(n_y):
            dfi = float(theta @ _dmonomials_idx(idx, v, i))
            if dfi != 0.0:
                sens += dfi * S[i]
        yh[s] = yn
        J[s] = sens
        y = [yn] + y[:-1]
        S = [sens] + S[:-1]
    return yh, J


@dataclass(frozen=True)
class FitReport:
    theta_linear: np.ndarray
    theta: np.ndarray
    lm_status: int
    lm_message: str
    lm_nfev: int
    train_nrmse_linear: float
    train_nrmse: float
    cost_initial: float
    cost_final: float


def fit_poly_narx(
    records: Sequence[Record], *, n_y: int, n_u: int, degree: int, Ts_s: float, u_center: float, u_scale: float,
    u_unit: str = "1", y_unit: str = "1", max_nfev: int = 200, terms: str = "full",
) -> tuple[PolyNARX, FitReport]:
    """Linear ARX (least squares) → polynomial NARX by LM on the simulation error.

    ``terms``: "full" (every monomial up to ``degree``) or "slip_dependent"
    (:func:`slip_dependent_exponents`). The LM problem stacks the free-run simulation errors of every record; its Jacobian comes
    from the sensitivity recursion d ŷ(k+1)/dθ = m(k) + Σ_i ∂f/∂y(k−i) · d ŷ(k−i)/dθ.
    """
    from scipy.optimize import least_squares

    if not records:
        raise ModelError("fit_poly_narx needs at least one record")
    if terms == "full":
        E = monomial_exponents(n_y + n_u, degree)
    elif terms == "slip_dependent":
        E = slip_dependent_exponents(n_y, n_u, degree)
    else:
        raise ModelError(f"terms must be 'full' or 'slip_dependent', got {terms!r}")
    idx = _factor_index(E)
    lin = fit_linear_arx(records, n_y, n_u, u_center=u_center, u_scale=u_scale)
    theta0 = np.zeros(E.shape[0])
    theta0[: lin.size] = lin  # the first 1 + n_y + n_u monomials are the affine ones, same order
    k0 = _start(n_y, n_u)
    targets = [r.y[k0 + 1 :] for r in records]

    def fun_jac(th):
        res, jac = [], []
        for r, t in zip(records, targets):
            yh, J = _sim_with_sensitivity(idx, th, n_y, n_u, u_center, u_scale, r)
            if not np.all(np.isfinite(yh)):
                yh = np.where(np.isfinite(yh), yh, 1e6)
                J = np.where(np.isfinite(J), J, 0.0)
            res.append(np.clip(yh - t, -1e6, 1e6))
            jac.append(np.clip(J, -1e9, 1e9))
        return np.concatenate(res), np.vstack(jac)

    cache: dict[str, Any] = {}

    def fun(th):
        r, J = fun_jac(th)
        cache["x"], cache["J"] = th.copy(), J
        return r

    def jac(th):
        if "x" in cache and np.array_equal(cache["x"], th):
            return cache["J"]
        return fun_jac(th)[1]

    with np.errstate(all="ignore"):  # trial steps may diverge; their residuals are clipped
        r0 = fun(theta0)
        res = least_squares(fun, theta0, jac=jac, method="lm", max_nfev=max_nfev, xtol=1e-10, ftol=1e-10)
    model = PolyNARX(n_y=n_y, n_u=n_u, Ts_s=Ts_s, u_center=u_center, u_scale=u_scale, exponents=E,
                     theta=res.x, u_unit=u_unit, y_unit=y_unit)
    y_all = np.concatenate(targets)
    den = np.linalg.norm(y_all - y_all.mean())
    report = FitReport(
        theta_linear=lin, theta=res.x, lm_status=int(res.status), lm_message=str(res.message), lm_nfev=int(res.nfev),
        train_nrmse_linear=float(np.linalg.norm(r0) / den), train_nrmse=float(np.linalg.norm(res.fun) / den),
        cost_initial=float(0.5 * r0 @ r0), cost_final=float(res.cost),
    )
    return model, report
