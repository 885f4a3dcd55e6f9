"""``rtctl reproduce msd-certify``: persistent feasibility of the MSD MPC (section 3.5.1).

Model (3.25): y[mm] = 0.0545 q^-2 / (1 - 1.902 q^-1 + 0.9264 q^-2) u[N] + n(t), i.e.
IOModel(A = [1, -1.902, 0.9264], B = [0, 0.0545], delay = 1, Ts = 10 ms), realised as (3.26)
with state x = [y(t) mm, y(t-1) mm, u(t-1) N]; |y| <= 2 mm, |u| <= 1 N; Nu = 1, N2 = 8;
nominal (γ = 0) and robust with an output disturbance |n| <= γ = 0.2 mm (3.26c: the current
output tightened to |y(t)| <= 1.8 mm). Volumes are in the state units, mm·mm·N = N·mm².

Keys: ``i_L`` determinedness index of the tunnel sets L_i(X) (held last input, the reading
under which (3.27) X_F(X,1,8) = K_1(X, L_7) is the MPC's feasible set; see
:mod:`rtctl.certify.sets`), ``i_K`` index of K_i(X, L_∞), ``volume_XF_1_8`` and
``volume_XF_1_32`` (Nu = 1, N2 = 8 and 32), ``persistent_1_8`` (corollary 3.3.2, nominal),
``robust_persistent_1_8`` (γ = 0.2), ``alg3``/``alg4``/``alg5`` ([Nu, N2], nominal).

Two readings of the set formulas (:class:`rtctl.certify.feasibility.Reading`): the top-level
keys use the exact feasible set of the Nu-move MPC (the tunnel set holds the stored input
u(t−1)); ``thesis_reading`` holds the same keys computed with fig. 3.1's
X_F(X, Nu, N2) = K_Nu(X, L_{N2−Nu}(X)) and lemma 3.2.1's tunnel set (a free held input, its
index that of the lifted recursion). ``fails_only_on_sliver`` (per persistent key, both
readings) is true only for a failed test whose violating set is negligible and has no
counterexample surviving simulation (:mod:`rtctl.certify.violation`).

Extra keys: ``volume_XF_alg3`` — X_F at algorithm 3's horizons (Nu = 1, N2 = i_L* + 1);
``i_L_lemma_3_2_1_projection`` — the determinedness index of lemma 3.2.1 read literally (a free
input held constant: O_i of the augmented system [x; u], projected; these projections equal
X_F(X, 1, i)) and ``alg3_lemma_3_2_1_projection`` = [1, that index + 1]; ``alg5_invariant_horizons``
([Nu*, N2*] with X_F control invariant); ``alg*_certified`` (the persistent test at the tuned
horizons); the same quantities for γ = 0.2 under ``robust``; ``volume_C_inf``; timings.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from rtctl.certify.algorithm10 import certify_io_model
from rtctl.certify.certificates import persistent_feasibility
from rtctl.certify.feasibility import Reading
from rtctl.certify.sets import NotFinitelyDetermined, max_control_invariant_set, reach_set, tunnel_sets_free_input
from rtctl.certify.tuning import algorithm3, algorithm4, algorithm5
from rtctl.control.models.iomodel import IOModel

MODEL = dict(A=[1.0, -1.902, 0.9264], B=[0.0, 0.0545], delay=1, Ts_s=0.01, u_unit="N", y_unit="mm")
U_BOUNDS = (-1.0, 1.0)  # N
Y_BOUNDS = (-2.0, 2.0)  # mm
GAMMA = 0.2  # mm
NU, N2 = 1, 8
MAX_ITER = 200


def _tuning(res, progress) -> dict:  # noqa: C901 (one block per algorithm)
    sys, F = res.system, res.sets
    out: dict = {}
    for name, alg, kw in (("alg3", algorithm3, {"max_iter": MAX_ITER}), ("alg4", algorithm4, {"max_iter": MAX_ITER}),
                          ("alg5", algorithm5, {"max_N2": 40})):
        t = time.perf_counter()
        try:
            tr = alg(sys, sets=F, **kw)
        except NotFinitelyDetermined as exc:
            out[name] = None
            out[f"{name}_note"] = str(exc)
            continue
        out[name] = tr.horizons
        if tr.invariant_horizons is not None:
            out["alg5_invariant_horizons"] = list(tr.invariant_horizons)
        cert = persistent_feasibility(sys, tr.Nu, tr.N2, sets=F, kind=res.certificate.kind)
        out[f"{name}_fails_only_on_sliver"] = cert.fails_only_on_sliver
        out[f"{name}_certified"] = cert.certified
        out[f"{name}_volume_XF"] = cert.volumes.get("X_F")
        out[f"{name}_time_s"] = round(time.perf_counter() - t, 3)
        progress(f"{name}: [Nu, N2] = {tr.horizons}, persistent test {'passed' if cert.certified else 'FAILED'}")
    return out


def _plot(res, out_dir: Path, name: str, title: str) -> str:
    from rtctl.certify.plot import plot_polytopes

    cert = res.certificate
    XF = cert.feasibility_set
    lhs = cert.lhs if cert.lhs is not None else reach_set(res.system, XF) & cert.next_set
    path = plot_polytopes(
        [XF, lhs], labels=[f"X_F(X,{cert.Nu},{cert.N2})", f"R(X_F) ∩ L_{cert.N2 - 1}(X)"],
        colors=["red", "cyan"], path=out_dir / name, title=title,
        axis_labels=("y(t) [mm]", "y(t-1) [mm]", "u(t-1) [N]"), figsize=(7.0, 6.0), alpha=0.15,
    )
    return path.name


def thesis_reading(model: IOModel, progress: Callable[[str], None]) -> dict:
    """The headline keys with fig. 3.1's composition and lemma 3.2.1's free held input."""
    progress("thesis reading: X_F = K_Nu(X, L_{N2-Nu}) with the free-held-input tunnel set")
    nom = certify_io_model(model, u_bounds=U_BOUNDS, y_bounds=Y_BOUNDS, Nu=NU, N2=N2, max_iter=MAX_ITER,
                           reading=Reading.THESIS)
    rob = certify_io_model(model, u_bounds=U_BOUNDS, y_bounds=Y_BOUNDS, Nu=NU, N2=N2, gamma=GAMMA,
                           max_iter=MAX_ITER, reading=Reading.THESIS)
    F, Fr = nom.sets, rob.sets
    tun, rtun = _tuning(nom, progress), _tuning(rob, progress)
    i_L, ri_L = nom.certificate.indices.get("i_L"), rob.certificate.indices.get("i_L")
    out = {
        "i_L": i_L,
        "i_K": nom.certificate.indices.get("i_K"),
        "volume_XF_1_8": F.feasibility(1, 8).volume(),
        "volume_XF_1_32": F.feasibility(1, 32).volume(),
        "persistent_1_8": nom.certificate.certified,
        "robust_persistent_1_8": rob.certificate.certified,
        **{k: tun.get(k) for k in ("alg3", "alg4", "alg5")},
        "volume_XF_alg3": F.feasibility(1, i_L + 1).volume() if i_L is not None else None,
        "N2_alg3": i_L + 1 if i_L is not None else None,
        "alg5_invariant_horizons": tun.get("alg5_invariant_horizons"),
        **{f"{k}_certified": tun.get(f"{k}_certified") for k in ("alg3", "alg4", "alg5")},
        **{f"{k}_volume_XF": tun.get(f"{k}_volume_XF") for k in ("alg3", "alg4", "alg5")},
        "certificate_1_8": nom.certificate.summary(),
        "robust": {
            "gamma_mm": GAMMA,
            "i_L": ri_L,
            "i_K": rob.certificate.indices.get("i_K"),
            "volume_XF_1_8": Fr.feasibility(1, 8).volume(),
            "volume_XF_1_32": Fr.feasibility(1, 32).volume(),
            "volume_XF_alg3": Fr.feasibility(1, ri_L + 1).volume() if ri_L is not None else None,
            **{k: rtun.get(k) for k in ("alg3", "alg4", "alg5", "alg5_invariant_horizons",
                                        "alg3_certified", "alg4_certified", "alg5_certified")},
            "certificate_1_8": rob.certificate.summary(),
        },
        "fails_only_on_sliver": {
            "persistent_1_8": nom.certificate.fails_only_on_sliver,
            "robust_persistent_1_8": rob.certificate.fails_only_on_sliver,
            **{k: tun.get(f"{k}_fails_only_on_sliver") for k in ("alg3", "alg4", "alg5")},
        },
    }
    progress(f"thesis reading: i_L = {i_L}, persistent_1_8 = {nom.certificate.certified}")
    return out


def run(out_dir: Path, progress: Callable[[str], None]) -> dict:
    out_dir = Path(out_dir)
    model = IOModel(**MODEL)
    timing: dict = {}

    t = time.perf_counter()
    progress("nominal: algorithm 10 (tunnel sets, X_F(X,1,8), reach set, subset test)")
    nom = certify_io_model(model, u_bounds=U_BOUNDS, y_bounds=Y_BOUNDS, Nu=NU, N2=N2, max_iter=MAX_ITER)
    timing["nominal_certificate_s"] = round(time.perf_counter() - t, 3)
    F = nom.sets
    i_L, i_K = nom.certificate.indices.get("i_L"), nom.certificate.indices.get("i_K")
    result: dict = {
        "i_L": i_L,
        "i_K": i_K,
        "volume_XF_1_8": F.feasibility(1, 8).volume(),
        "volume_XF_1_32": F.feasibility(1, 32).volume(),
        "persistent_1_8": nom.certificate.certified,
    }
    progress(f"nominal: i_L = {i_L}, i_K = {i_K}, persistent_1_8 = {nom.certificate.certified}")

    t = time.perf_counter()
    progress("robust (gamma = 0.2 mm): algorithm 10 on the output admissible set")
    rob = certify_io_model(model, u_bounds=U_BOUNDS, y_bounds=Y_BOUNDS, Nu=NU, N2=N2, gamma=GAMMA, max_iter=MAX_ITER)
    timing["robust_certificate_s"] = round(time.perf_counter() - t, 3)
    result["robust_persistent_1_8"] = rob.certificate.certified

    t = time.perf_counter()
    tun = _tuning(nom, progress)
    timing["tuning_s"] = round(time.perf_counter() - t, 3)
    result.update({k: tun.get(k) for k in ("alg3", "alg4", "alg5")})

    # extras
    result["volume_XF_alg3"] = F.feasibility(1, i_L + 1).volume() if i_L is not None else None
    result["N2_alg3"] = i_L + 1 if i_L is not None else None
    free = tunnel_sets_free_input(nom.system, MAX_ITER)
    result["i_L_lemma_3_2_1_projection"] = free.index
    result["alg3_lemma_3_2_1_projection"] = [1, free.index + 1] if free.converged else None
    result["alg5_invariant_horizons"] = tun.get("alg5_invariant_horizons")
    for k in ("alg3", "alg4", "alg5"):
        result[f"{k}_certified"] = tun.get(f"{k}_certified")
        result[f"{k}_volume_XF"] = tun.get(f"{k}_volume_XF")
    cinf = max_control_invariant_set(nom.system, MAX_ITER)
    result["volume_C_inf"] = cinf.limit.volume() if cinf.converged else None
    result["i_C"] = cinf.index
    result["volume_X"] = nom.system.X.volume()
    result["certificate_1_8"] = nom.certificate.summary()

    t = time.perf_counter()
    rtun = _tuning(rob, progress)
    timing["robust_tuning_s"] = round(time.perf_counter() - t, 3)
    Fr = rob.sets
    ri_L = rob.certificate.indices.get("i_L")
    result["robust"] = {
        "gamma_mm": GAMMA,
        "i_L": ri_L,
        "i_K": rob.certificate.indices.get("i_K"),
        "volume_XF_1_8": Fr.feasibility(1, 8).volume(),
        "volume_XF_1_32": Fr.feasibility(1, 32).volume(),
        "volume_XF_alg3": Fr.feasibility(1, ri_L + 1).volume() if ri_L is not None else None,
        **{k: rtun.get(k) for k in ("alg3", "alg4", "alg5", "alg5_invariant_horizons",
                                    "alg3_certified", "alg4_certified", "alg5_certified")},
        "certificate_1_8": rob.certificate.summary(),
    }

    t = time.perf_counter()
    result["thesis_reading"] = thesis_reading(model, progress)
    timing["thesis_reading_s"] = round(time.perf_counter() - t, 3)
    result["fails_only_on_sliver"] = {
        "persistent_1_8": nom.certificate.fails_only_on_sliver,
        "robust_persistent_1_8": rob.certificate.fails_only_on_sliver,
        **{k: tun.get(f"{k}_fails_only_on_sliver") for k in ("alg3", "alg4", "alg5")},
    }

    t = time.perf_counter()
    plots = [
        _plot(nom, out_dir, "fig3_3_persistent_msd.png",
              "Fig. 3.3: R(X_F(X,1,8)) ∩ L_7(X) (cyan) ⊆ X_F(X,1,8) (red)"),
        _plot(rob, out_dir, "fig3_4_robust_persistent_msd.png",
              "Fig. 3.4: R(X̃_F(X,1,8)) ∩ L̃_7(X) (cyan) ⊆ X̃_F(X,1,8) (red), γ = 0.2 mm"),
    ]
    timing["plots_s"] = round(time.perf_counter() - t, 3)
    result["plots"] = plots
    result["timing_s"] = timing
    return result
