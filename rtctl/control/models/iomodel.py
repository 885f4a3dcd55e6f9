"""Input-output models (thesis eq. 2.1–2.2, 2.23–2.24).

SISO:  y(t) = q^-d B/A u(t) + C/D e(t),   A, C, D monic, B = b1 q^-1 + ... (strictly proper).
MIMO:  AD y(t) = B u(t) + C e(t)           with polynomial matrices (delay absorbed in B).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import signal as sps

from rtctl.control.models.polynomial import as_poly, shift
from rtctl.errors import ModelError


@dataclass(frozen=True)
class IOModel:
    """SISO input-output model y = q^-d B/A u + C/D e (eq. 2.1).

    ``A, B, C, D`` are coefficient lists in q^-1; ``B[0]`` must be 0 (b1 q^-1 + ...).
    ``delay`` is d in samples, ``Ts_s`` the sampling time in seconds.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray = field(default_factory=lambda: np.array([1.0]))
    D: np.ndarray = field(default_factory=lambda: np.array([1.0]))
    delay: int = 0
    Ts_s: float = 1.0
    u_unit: str = "1"
    y_unit: str = "1"

    def __post_init__(self):
        object.__setattr__(self, "A", as_poly(self.A, "A", monic=True))
        object.__setattr__(self, "B", as_poly(self.B, "B"))
        object.__setattr__(self, "C", as_poly(self.C, "C", monic=True))
        object.__setattr__(self, "D", as_poly(self.D, "D", monic=True))
        if self.B[0] != 0.0:
            raise ModelError(
                f"B[0] = {self.B[0]} but B must be strictly proper (B = b1 q^-1 + ...): prepend a 0"
            )
        if not np.any(self.B != 0):
            raise ModelError("B is identically zero: the input has no effect on the output")
        if int(self.delay) != self.delay or self.delay < 0:
            raise ModelError(f"delay must be a non-negative integer number of samples, got {self.delay}")
        if not (self.Ts_s > 0):
            raise ModelError(f"Ts_s must be > 0, got {self.Ts_s}")

    # -- structure -------------------------------------------------------------------------
    @property
    def Bd(self) -> np.ndarray:
        """q^-d B: the numerator with the delay absorbed (theorem 2.4.1)."""
        return shift(self.B, self.delay)

    @property
    def na(self) -> int:
        return len(self.A) - 1

    @property
    def nb(self) -> int:
        """Degree of q^-d B."""
        return len(self.Bd) - 1

    @property
    def nc(self) -> int:
        return len(self.C) - 1

    @property
    def nd(self) -> int:
        return len(self.D) - 1

    @property
    def dead_time(self) -> int:
        """Number of leading zero impulse-response samples (>= 1)."""
        return int(np.flatnonzero(self.Bd)[0])

    @property
    def has_noise_model(self) -> bool:
        return not (self.C.size == 1 and self.D.size == 1)

    # -- simulation ------------------------------------------------------------------------
    def simulate(self, u, e=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Simulate from rest: returns (y, yhat, n) with yhat = q^-d B/A u and n = C/D e."""
        u = np.asarray(u, dtype=float)
        yhat = sps.lfilter(self.Bd, self.A, u)
        if e is None:
            n = np.zeros_like(yhat)
        else:
            n = sps.lfilter(self.C, self.D, np.asarray(e, dtype=float))
        return yhat + n, yhat, n

    def impulse_response(self, n_samples: int) -> np.ndarray:
        """h_0..h_{n-1} of q^-d B/A (h_0 = 0)."""
        imp = np.zeros(n_samples)
        imp[0] = 1.0
        return sps.lfilter(self.Bd, self.A, imp)

    def step_response(self, n_samples: int) -> np.ndarray:
        """s_0..s_{n-1} of q^-d B/A (cumulative sum of the impulse response)."""
        return np.cumsum(self.impulse_response(n_samples))

    def dc_gain(self) -> float:
        den = self.A.sum()
        if abs(den) < 1e-14:
            return np.inf
        return float(self.Bd.sum() / den)


@dataclass(frozen=True)
class MIMOIOModel:
    """Multivariable model AD y = B u + C e (eq. 2.23–2.24); delay absorbed in B.

    ``AD``: (na+1, ny, ny) with AD[0] = I; ``B``: (nb+1, ny, nu) with B[0] = 0;
    ``C``: (nc+1, ny, ny) with C[0] = I.
    """

    AD: np.ndarray
    B: np.ndarray
    C: np.ndarray | None = None
    Ts_s: float = 1.0

    def __post_init__(self):
        AD = np.asarray(self.AD, dtype=float)
        B = np.asarray(self.B, dtype=float)
        if AD.ndim != 3 or AD.shape[1] != AD.shape[2]:
            raise ModelError(f"AD must have shape (na+1, ny, ny), got {AD.shape}")
        ny = AD.shape[1]
        if not np.allclose(AD[0], np.eye(ny)):
            raise ModelError("AD[0] must be the identity (monic polynomial matrix)")
        if B.ndim != 3 or B.shape[1] != ny:
            raise ModelError(f"B must have shape (nb+1, ny={ny}, nu), got {B.shape}")
        if np.any(B[0] != 0):
            raise ModelError("B[0] must be zero: the model must be strictly proper")
        C = np.eye(ny)[None] if self.C is None else np.asarray(self.C, dtype=float)
        if C.ndim != 3 or C.shape[1:] != (ny, ny) or not np.allclose(C[0], np.eye(ny)):
            raise ModelError(f"C must have shape (nc+1, {ny}, {ny}) with C[0] = I")
        object.__setattr__(self, "AD", AD)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "C", C)

    @property
    def ny(self) -> int:
        return self.AD.shape[1]

    @property
    def nu(self) -> int:
        return self.B.shape[2]

    @property
    def na(self) -> int:
        return self.AD.shape[0] - 1

    @property
    def nb(self) -> int:
        return self.B.shape[0] - 1

    @property
    def nc(self) -> int:
        return self.C.shape[0] - 1

    def simulate(self, u, e=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Direct recursion of AD yhat = B u and AD n = C e from rest; returns (y, yhat, n).

        ``u`` has shape (T, nu), ``e`` (T, ny).
        """
        u = np.asarray(u, dtype=float).reshape(-1, self.nu)
        T = u.shape[0]
        e = np.zeros((T, self.ny)) if e is None else np.asarray(e, dtype=float).reshape(T, self.ny)
        yhat = np.zeros((T, self.ny))
        n = np.zeros((T, self.ny))
        for t in range(T):
            acc_y = np.zeros(self.ny)
            acc_n = e[t].copy()
            for i in range(1, self.na + 1):
                if t - i >= 0:
                    acc_y -= self.AD[i] @ yhat[t - i]
                    acc_n -= self.AD[i] @ n[t - i]
            for i in range(1, self.nb + 1):
                if t - i >= 0:
                    acc_y += self.B[i] @ u[t - i]
            for i in range(1, self.nc + 1):
                if t - i >= 0:
                    acc_n += self.C[i] @ e[t - i]
            yhat[t] = acc_y
            n[t] = acc_n
        return yhat + n, yhat, n


@dataclass(frozen=True)
class IOModelConfig:
    """[task.model]: y = q^-delay B/A u + C/D e (eq. 2.1), coefficients in q^-1."""

    A: list[float]
    B: list[float]
    C: list[float] = field(default_factory=lambda: [1.0])
    D: list[float] = field(default_factory=lambda: [1.0])
    delay: int = 0
    Ts_s: float = 0.01

    def build(self, u_unit: str, y_unit: str) -> IOModel:
        return IOModel(A=self.A, B=self.B, C=self.C, D=self.D, delay=self.delay, Ts_s=self.Ts_s, u_unit=u_unit, y_unit=y_unit)
