"""``rtctl reproduce flight-certify``: persistent feasibility of the pitch MPC (section 3.5.2).

Model used (stated exactly): the rotational equation (3.33) I_yy θ'' = M with I_yy = 1000 kg m²,
i.e. the double integrator θ'' = M / I_yy, discretised with a zero-order hold at Ts = 0.05 s:

    θ(t) = b (q^-1 + q^-2) / (1 - 2 q^-1 + q^-2) M(t),   b = Ts² / (2 I_yy) = 1.25e-6 rad/(N m)

(IOModel(A = [1, -2, 1], B = [0, b, b], delay = 0, Ts = 0.05 s), from
:func:`rtctl.control.models.zoh.zoh_iomodel` and checked against the closed form), realised as
x = [θ(t) rad, θ(t-1) rad, M(t-1) N m]; constraints |M| <= 5 N m, |θ| <= 0.1867 rad (on every
θ entry of the state), nominal (no disturbance), regulation to θ = 0; Nu = 2, N2 = 12;
X_F(X, 2, 12) = K_2(X, L_10(X)) (3.37) and the test (3.38)
R(X_F(X,2,12)) ∩ X_F(X,1,11) ⊆ X_F(X,2,12). Volume in rad²·N m.

Keys: ``persistent_2_12``, ``volume_XF``. Extra keys: the certificate summary (with a
counterexample when the test fails), the tunnel-set index (a held moment makes θ drift, so
the tunnel sets of a double integrator are not finitely determined), and the same test for
a variant with unit gain θ'' = M (moment read in kN·m with I_yy = 1000 kg m², so |M| <= 5
means 5 kN·m), with a scan over N2 for Nu = 2, since the physical moment bound (a
0.005 rad/s² angular acceleration) cannot stop the pitch within a 0.6 s horizon.

``thesis_reading`` repeats the keys with fig. 3.1's X_F(X, 2, 12) = K_2(X, L_10(X)) and lemma
3.2.1's free-held-input tunnel set; ``fails_only_on_sliver`` (both readings) flags a failed
test whose violating set is negligible with no counterexample surviving simulation.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rtctl.certify.algorithm10 import certify_io_model
from rtctl.certify.certificates import persistent_feasibility
from rtctl.certify.feasibility import Reading
from rtctl.control.models.zoh import zoh_iomodel

IYY_KG_M2 = 1000.0
TS_S = 0.05
M_MAX_NM = 5.0
THETA_MAX_RAD = 0.1867
NU, N2 = 2, 12
MAX_ITER = 60
SCAN_N2 = range(3, 31)


def pitch_model(gain: float = 1.0 / IYY_KG_M2):
    """ZOH double integrator θ'' = gain · M at Ts = 0.05 s as an IOModel."""
    return zoh_iomodel([[0.0, 1.0], [0.0, 0.0]], [0.0, gain], [1.0, 0.0], TS_S, u_unit="N m", y_unit="rad")


def _plot(res, out_dir: Path, name: str, title: str) -> str:
    import warnings

    from rtctl.certify.plot import plot_polytopes

    cert = res.certificate
    fig = plot_polytopes(
        [cert.feasibility_set, cert.lhs],
        labels=[f"X_F(X,{cert.Nu},{cert.N2})", f"R(X_F) ∩ X_F(X,{cert.Nu - 1},{cert.N2 - 1})"],
        colors=["red", "cyan"], title=title, axis_labels=("θ(t) [rad]", "θ(t-1) [rad]", "M(t-1) [N m]"),
        figsize=(7.0, 6.0), alpha=0.15,
    )
    ce = cert.counterexample
    if ce is not None:  # mark the successor state where the MPC is infeasible
        ax = fig.axes[0]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ax.scatter([ce.x_next[0]], [ce.x_next[1]], [ce.x_next[2]], color="black", marker="x", s=60,
                       label="counterexample x(t+1)")
    path = out_dir / name
    fig.savefig(path, format="png", bbox_inches="tight")
    return path.name


def _reading(reading: Reading, progress: Callable[[str], None]) -> tuple[dict, object, object]:
    """Headline keys of one reading (and the two algorithm-10 results for the plots)."""
    res = certify_io_model(pitch_model(), u_bounds=(-M_MAX_NM, M_MAX_NM), y_bounds=(-THETA_MAX_RAD, THETA_MAX_RAD),
                           Nu=NU, N2=N2, max_iter=MAX_ITER, reading=reading)
    cert = res.certificate
    var = certify_io_model(pitch_model(1.0), u_bounds=(-M_MAX_NM, M_MAX_NM),
                           y_bounds=(-THETA_MAX_RAD, THETA_MAX_RAD), Nu=NU, N2=N2, max_iter=MAX_ITER,
                           compute_indices=False, reading=reading)
    scan = [n2 for n2 in SCAN_N2 if persistent_feasibility(var.system, NU, n2, sets=var.sets, assess=False).certified]
    out = {
        "persistent_2_12": cert.certified,
        "volume_XF": cert.volumes.get("X_F"),
        "i_L": cert.indices.get("i_L"),
        "i_L_note": f"tunnel sets not finitely determined within {MAX_ITER} iterations"
        if cert.indices.get("i_L") is None else None,
        "certificate": cert.summary(),
        "variant_unit_gain": {
            "persistent_2_12": var.certificate.certified,
            "volume_XF": var.certificate.volumes.get("X_F"),
            "certificate": var.certificate.summary(),
            f"certified_N2_for_Nu_2_in_{SCAN_N2.start}_{SCAN_N2.stop - 1}": scan,
        },
        "fails_only_on_sliver": {"persistent_2_12": cert.fails_only_on_sliver,
                                 "variant_unit_gain.persistent_2_12": var.certificate.fails_only_on_sliver},
    }
    progress(f"{reading.value} reading: persistent_2_12 = {cert.certified} ({cert.reason})")
    return out, res, var


def run(out_dir: Path, progress: Callable[[str], None]) -> dict:
    out_dir = Path(out_dir)
    timing: dict = {}
    model = pitch_model()
    b = TS_S**2 / (2 * IYY_KG_M2)
    if not (np.allclose(model.A, [1, -2, 1]) and np.allclose(model.B, [0, b, b], rtol=1e-9, atol=1e-15)):
        raise RuntimeError(f"ZOH pitch model differs from the closed form: A={model.A}, B={model.B}")

    t = time.perf_counter()
    progress("pitch MPC (Nu = 2, N2 = 12): algorithm 10, exact reading, and the unit-gain variant")
    exact, res, var = _reading(Reading.EXACT, progress)
    cert = res.certificate
    timing["exact_reading_s"] = round(time.perf_counter() - t, 3)
    result: dict = {
        "persistent_2_12": exact["persistent_2_12"],
        "volume_XF": exact["volume_XF"],
        "model": {"A": [float(a) for a in model.A], "B": [float(v) for v in model.B], "delay": 0, "Ts_s": TS_S,
                  "state": list(res.system.state_names), "u_bounds_Nm": [-M_MAX_NM, M_MAX_NM],
                  "theta_bounds_rad": [-THETA_MAX_RAD, THETA_MAX_RAD]},
        "i_L": exact["i_L"],
        "i_L_note": exact["i_L_note"],
        "certificate": exact["certificate"],
        "variant_unit_gain": {"model_B": [float(v) for v in pitch_model(1.0).B], **exact["variant_unit_gain"]},
        "fails_only_on_sliver": exact["fails_only_on_sliver"],
    }
    t = time.perf_counter()
    progress("thesis reading: fig. 3.1 with the free-held-input tunnel set")
    result["thesis_reading"] = _reading(Reading.THESIS, progress)[0]
    timing["thesis_reading_s"] = round(time.perf_counter() - t, 3)

    t = time.perf_counter()
    result["plots"] = [
        _plot(res, out_dir, "fig3_6b_persistent_flight.png",
              f"Fig. 3.6(b): R(X_F(X,2,12)) ∩ X_F(X,1,11) (cyan) vs X_F(X,2,12) (red) — "
              f"{'certified' if cert.certified else 'NOT certified'}"),
        _plot(var, out_dir, "fig3_6b_variant_unit_gain.png",
              f"unit-gain variant: R(X_F(X,2,12)) ∩ X_F(X,1,11) (cyan) vs X_F(X,2,12) (red) — "
              f"{'certified' if var.certificate.certified else 'NOT certified'}"),
    ]
    timing["plots_s"] = round(time.perf_counter() - t, 3)
    result["timing_s"] = timing
    return result
