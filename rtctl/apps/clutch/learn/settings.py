"""The comparison's settings from an optional TOML file (``rtctl reproduce clutch-learning
--config FILE``), checked before anything runs: every bad value is a ConfigError naming its
key (the CLI prints it and exits 2). Sections and keys::

    [budget]  trials_nominal, trials_robust, nmpc_engagements_nominal, nmpc_engagements_robust,
              ga_robust_generations, pgpe_robust_updates
    [ga]      population, generations, elite, tournament, crossover_rate, mutation_rate, mutation_sigma,
              mutation_decay, mutation_sigma_min
    [pgpe]    updates, alpha_mu, alpha_sigma, sigma0, baseline_rate, symmetric, pairs_per_update,
              alpha_decay_updates
    [reward]  gamma, k1, k2, jerk_scale
    [ilc]     alpha_fill, q_fill_Hz, alpha_slip, q_slip_Hz, high_level_every, slope_anchor, block_cues
    [io]      gamma, eta_z, eta_p1, eta_x, forgetting, x_trans_contact_tol_s, ... (every IOConfig field)

The ILC designs are checked against (B.2) here (refused with the spectral radius printed).
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

from rtctl.apps.clutch.learn.ga import GAConfig
from rtctl.apps.clutch.learn.ilc_clutch import ILC2LConfig, check_designs
from rtctl.apps.clutch.learn.io_clutch import IOConfig
from rtctl.apps.clutch.learn.methods import Budget
from rtctl.apps.clutch.learn.pgpe import PGPEConfig
from rtctl.apps.clutch.learn.reward import RewardConfig
from rtctl.errors import ConfigError

_SECTIONS = {"ga": GAConfig, "pgpe": PGPEConfig, "reward": RewardConfig, "ilc": ILC2LConfig, "io": IOConfig}
_BUDGET_KEYS = ("trials_nominal", "trials_robust", "nmpc_engagements_nominal", "nmpc_engagements_robust",
                "ga_robust_generations", "pgpe_robust_updates")


def _make(cls, values: dict, section: str, file: str | None):
    known = {f.name for f in dataclasses.fields(cls)} - {"two_level"}
    for k in values:
        if k not in known:
            raise ConfigError(f"unknown key (known: {', '.join(sorted(known))})", file=file, key=f"{section}.{k}")
    try:
        return cls(**{**{f.name: getattr(cls(), f.name) for f in dataclasses.fields(cls)}, **values})
    except ConfigError as e:
        raise ConfigError(str(e).split(": ", 1)[-1], file=file, key=e.key or section) from None
    except (TypeError, ValueError) as e:
        raise ConfigError(str(e), file=file, key=section) from None


def load_budget(path: str | None, *, quick: bool = False) -> Budget:
    data = tomllib.loads(Path(path).read_text()) if path else {}
    file = str(path) if path else None
    for s in data:
        if s not in _SECTIONS and s != "budget":
            raise ConfigError(f"unknown section (known: budget, {', '.join(_SECTIONS)})", file=file, key=s)
    parts = {s: _make(cls, data.get(s, {}), s, file) for s, cls in _SECTIONS.items()}
    b = data.get("budget", {})
    for k, v in b.items():
        if k not in _BUDGET_KEYS:
            raise ConfigError(f"unknown key (known: {', '.join(_BUDGET_KEYS)})", file=file, key=f"budget.{k}")
        if not isinstance(v, int) or v < 1:
            raise ConfigError(f"must be an integer >= 1, got {v!r}", file=file, key=f"budget.{k}")
    ilc = parts["ilc"]
    for key in ("alpha_fill", "alpha_slip"):
        if not getattr(ilc, key) >= 0:
            raise ConfigError(f"learning gain must be >= 0, got {getattr(ilc, key)}", file=file, key=f"ilc.{key}")
    try:
        check_designs(ilc)
    except ConfigError as e:
        key = {"ilc_fill.alpha": "ilc.alpha_fill", "ilc_slip.alpha": "ilc.alpha_slip"}.get(e.key, "ilc")
        raise ConfigError(str(e).split(": ", 1)[-1], file=file, key=key) from None
    return Budget(ga=parts["ga"], pgpe=parts["pgpe"], reward=parts["reward"], ilc=ilc, io=parts["io"],
                  **{k: int(v) for k, v in b.items()})
