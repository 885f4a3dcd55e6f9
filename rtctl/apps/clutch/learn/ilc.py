"""First-order iterative learning control (thesis B.2.1, eqs. B.1-B.3).

    u_{i+1}(k) = Q(q⁻¹) (u_i(k) + L(q⁻¹) e_i(k))                                  (B.1)
    |Q(e^{jω}) (1 − L(e^{jω}) P(e^{jω}))| < 1   for every ω  (monotonic convergence) (B.2)
    E_∞ = (1 − Q) / (1 − Q (1 − L P)) · R                                         (B.3)

Design (:class:`ILCDesign`): the linearised model P̂(q⁻¹) = b q^{−d} / A(q⁻¹) (a monomial
numerator: (5.33) is 0.234 q⁻²/A(q⁻¹)), L = α P̂⁻¹ = (α/b) q^{d} A(q⁻¹) — a non-causal FIR,
applied between trials on the whole recorded error (samples beyond the trial count as 0), and
Q a zero-phase low-pass (Butterworth of ``q_order`` at ``q_cutoff_Hz`` run forwards and
backwards: Q(e^{jω}) = |H(e^{jω})|², real, 0 ≤ Q ≤ 1).

:func:`convergence_gain` evaluates max_ω |Q(1 − L P)| of (B.2) on a frequency grid for a plant
FRF P (the model itself or another estimate of the plant); on a periodic (circulant) trial of
N samples, on the N-point DFT grid, it is exactly the spectral radius of the trial-to-trial
error map, which tests/test_clutch_learn_ilc.py checks against a direct simulation.
:meth:`ILCDesign.check` refuses a design whose gain is ≥ 1 (ConfigError naming ``ilc.alpha``
and printing the value).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal as sps

from rtctl.errors import ConfigError


@dataclass(frozen=True)
class ILCDesign:
    b: float  # numerator gain of P̂ (output unit per input unit)
    a: tuple  # A(q⁻¹) = 1 + a1 q⁻¹ + ... (a[0] = 1)
    delay: int  # d: input-to-output delay in samples
    alpha: float  # learning gain, L = α P̂⁻¹
    q_cutoff_Hz: float
    Ts_s: float
    q_order: int = 2
    name: str = "ilc"

    def __post_init__(self):
        if not (np.isfinite(self.alpha) and self.alpha >= 0):
            raise ConfigError(f"{self.name}: learning gain alpha must be >= 0, got {self.alpha}", key=f"{self.name}.alpha")
        if not (np.isfinite(self.b) and self.b != 0):
            raise ConfigError(f"{self.name}: model gain b must be finite and non-zero, got {self.b}", key=f"{self.name}.b")
        if not abs(self.a[0] - 1.0) < 1e-12:
            raise ConfigError(f"{self.name}: A(q^-1) must be monic, got a[0] = {self.a[0]}", key=f"{self.name}.a")
        if int(self.delay) != self.delay or self.delay < 0:
            raise ConfigError(f"{self.name}: delay must be an integer >= 0, got {self.delay}", key=f"{self.name}.delay")
        if not 0 < self.q_cutoff_Hz < 0.5 / self.Ts_s:
            raise ConfigError(f"{self.name}: Q cut-off must be in (0, Nyquist), got {self.q_cutoff_Hz}",
                              key=f"{self.name}.q_cutoff_Hz")

    # -- frequency responses ------------------------------------------------------------------
    def _sos(self) -> np.ndarray:
        return sps.butter(int(self.q_order), self.q_cutoff_Hz, btype="low", fs=1.0 / self.Ts_s, output="sos")

    def Q_frf(self, w: np.ndarray) -> np.ndarray:
        _, h = sps.sosfreqz(self._sos(), worN=np.asarray(w, float))
        return np.abs(h) ** 2  # forward-backward: |H|², zero phase

    def L_frf(self, w: np.ndarray) -> np.ndarray:
        z1 = np.exp(-1j * np.asarray(w, float))  # q⁻¹ on the unit circle
        A = sum(c * z1 ** j for j, c in enumerate(self.a))
        return self.alpha / self.b * A * z1 ** (-int(self.delay))

    def model_frf(self, w: np.ndarray) -> np.ndarray:
        return plant_frf(self.b, self.a, self.delay, w)

    # -- (B.2) and (B.3) -------------------------------------------------------------------
    def check(self, plants: dict[str, np.ndarray] | None = None, w: np.ndarray | None = None) -> dict[str, float]:
        """(B.2) against the model and every FRF in ``plants`` (on grid ``w``); ConfigError if
        any gain is ≥ 1. Returns the gain per plant."""
        w = default_grid() if w is None else w
        gains = {"model": convergence_gain(self, self.model_frf(w), w)}
        for k, P in (plants or {}).items():
            gains[k] = convergence_gain(self, P, w)
        bad = {k: g for k, g in gains.items() if not g < 1.0}
        if bad:
            txt = ", ".join(f"{k}: {g:.4f}" for k, g in bad.items())
            raise ConfigError(f"{self.name}: L = {self.alpha} P^-1 fails the monotonic-convergence condition (B.2): "
                              f"spectral radius max|Q(1 - L P)| = {txt} (must be < 1)", key=f"{self.name}.alpha")
        return gains

    # -- (B.1) -------------------------------------------------------------------------------
    def apply_L(self, e: np.ndarray) -> np.ndarray:
        """(L e)(k) = (α/b) Σ_j a_j e(k + d − j), with e = 0 outside the trial (non-causal FIR).

        The last d samples get no correction: their inputs do not reach the trial's output
        (delay d), so the error cannot tell them anything (learning them anyway integrates an
        unobservable mode: measured, the lifted iteration then diverges although (B.2) holds).
        """
        e = np.asarray(e, float)
        n, d = e.size, int(self.delay)
        out = np.zeros(n)
        for j, c in enumerate(self.a):
            sh = d - j  # out[k] += c e[k + sh]
            if sh >= 0:
                out[: max(0, n - sh)] += c * e[sh:]
            else:
                out[-sh:] += c * e[: n + sh]
        if d > 0:
            out[max(0, n - d):] = 0.0
        return self.alpha / self.b * out

    def apply_Q(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        if x.size < 16:
            return x.copy()
        return sps.sosfiltfilt(self._sos(), x, padtype="odd", padlen=min(x.size - 1, 3 * 2 * int(self.q_order) * 10))

    def update(self, u: np.ndarray, e: np.ndarray) -> np.ndarray:
        """(B.1): the next trial's input from this trial's input and tracking error."""
        return self.apply_Q(np.asarray(u, float) + self.apply_L(e))


def plant_frf(b: float, a, delay: int, w: np.ndarray) -> np.ndarray:
    z1 = np.exp(-1j * np.asarray(w, float))
    A = sum(c * z1 ** j for j, c in enumerate(a))
    return b * z1 ** int(delay) / A


def default_grid(n: int = 2048) -> np.ndarray:
    """ω in (0, π] rad/sample (ω = 0 excluded: an integrating plant has no finite FRF there)."""
    return np.linspace(np.pi / n, np.pi, n)


def convergence_gain(design: ILCDesign, P: np.ndarray, w: np.ndarray) -> float:
    """max_ω |Q(e^{jω})(1 − L(e^{jω}) P(e^{jω}))| of (B.2)."""
    return float(np.max(np.abs(design.Q_frf(w) * (1.0 - design.L_frf(w) * P))))


def remaining_error(design: ILCDesign, P: np.ndarray, R: np.ndarray, w: np.ndarray) -> np.ndarray:
    """E_∞(e^{jω}) of (B.3) for a reference spectrum R on grid w."""
    Q = design.Q_frf(w)
    return (1.0 - Q) / (1.0 - Q * (1.0 - design.L_frf(w) * P)) * R
