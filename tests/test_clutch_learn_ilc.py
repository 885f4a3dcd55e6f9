"""ILC (B.1)-(B.3): the (B.2) gain against a direct simulation of the error recursion."""

import numpy as np
import pytest

from rtctl.apps.clutch.learn.ilc import ILCDesign, convergence_gain, plant_frf, remaining_error
from rtctl.errors import ConfigError

A533 = (1.0, -2.736, 2.515, -0.7764)  # (5.33)
B533 = 0.234


def _design(alpha, fc=40.0):
    return ILCDesign(b=B533, a=A533, delay=2, alpha=alpha, q_cutoff_Hz=fc, Ts_s=1e-3)


def _circulant_recursion(design, b_true, a_true, d_true, n, iters, seed=0):
    """e_{i+1} from e_i by the periodic (circulant) trial: y = P u, u <- Q(u + L e), all by DFT."""
    w = 2 * np.pi * np.arange(n) / n
    w[0] = 1e-9
    P = plant_frf(b_true, a_true, d_true, w)
    Q = design.Q_frf(w)
    L = design.L_frf(w)
    rng = np.random.default_rng(seed)
    r = rng.normal(size=n)
    u = np.zeros(n)
    errs = []
    for _ in range(iters):
        e = r - np.real(np.fft.ifft(P * np.fft.fft(u)))
        errs.append(e)
        u = np.real(np.fft.ifft(Q * (np.fft.fft(u) + L * np.fft.fft(e))))
    return errs, w, P


@pytest.mark.parametrize("alpha,b_true", [(0.5, B533), (0.5, 0.7 * B533), (0.9, 1.3 * B533)])
def test_b2_gain_is_the_spectral_radius_of_the_error_recursion(alpha, b_true):
    design = _design(alpha)
    n = 256
    errs, w, P = _circulant_recursion(design, b_true, A533, 2, n, 40)
    rho = convergence_gain(design, P, w)
    # the trial-to-trial map of e_i - e_inf is Q(1 - LP) (circulant): the increments contract
    # at its spectral radius; measure it from the simulation (ratio of successive increments)
    d = [np.linalg.norm(errs[i + 1] - errs[i]) for i in range(len(errs) - 1)]
    d = [x for x in d if x > 1e-8 * d[0]]  # above the rounding floor
    measured = (d[-1] / d[-6]) ** 0.2
    assert measured == pytest.approx(rho, rel=5e-2)  # from below: many eigenvalues near the top
    # and the direct eigenvalues of the lifted circulant operator agree
    M = np.real(np.fft.ifft(design.Q_frf(w) * (1 - design.L_frf(w) * P)))
    C = np.array([np.roll(M, k) for k in range(n)]).T
    assert np.max(np.abs(np.linalg.eigvals(C))) == pytest.approx(rho, rel=1e-6)


def test_b3_remaining_error_matches_the_converged_simulation():
    design = _design(0.6, fc=30.0)
    n = 128
    errs, w, P = _circulant_recursion(design, 0.8 * B533, A533, 2, n, 3000, seed=3)
    rng = np.random.default_rng(3)
    R = np.fft.fft(rng.normal(size=n))
    E = remaining_error(design, P, R, w)
    assert np.real(np.fft.ifft(E)) == pytest.approx(errs[-1], abs=1e-6)


def test_check_refuses_a_failing_L_with_the_radius():
    ok = _design(0.5).check()
    assert ok["model"] < 1
    w = np.linspace(1e-3, np.pi, 512)
    with pytest.raises(ConfigError, match=r"spectral radius .*model: 1\.[0-9]+") as exc:
        _design(2.5).check(w=w)
    assert exc.value.key == "ilc.alpha"
    with pytest.raises(ConfigError, match="ilc.alpha"):
        _design(-0.1)


def test_time_domain_update_contracts_on_a_long_trial_and_diverges_when_b2_fails():
    """(B.1) as applied between clutch trials (non-circular) on a linear plant."""
    from scipy import signal as sps

    n = 600
    r = np.concatenate([np.zeros(50), np.ones(300), 1 - np.linspace(0, 1, 250)])
    num = np.r_[0, 0, 0.8 * B533]

    def errs(design, iters):
        u = np.zeros(n)
        out = []
        for _ in range(iters):
            e = r - sps.lfilter(num, A533, u)
            out.append(np.linalg.norm(e))
            u = design.update(u, e)
        return out

    good = errs(_design(0.5, fc=20.0), 30)
    assert good[-1] < 0.2 * good[0]
    assert all(b <= a * 1.0001 for a, b in zip(good, good[1:]))  # monotonic (B.2 holds)
    bad = errs(ILCDesign(b=B533, a=A533, delay=2, alpha=2.6, q_cutoff_Hz=200.0, Ts_s=1e-3), 30)
    assert bad[-1] > bad[0]
