"""Thesis reproductions run by ``rtctl reproduce CASE``.

Each case lives in its own module with a function ``run(out_dir: pathlib.Path,
progress: Callable[[str], None]) -> dict`` that writes its plots into ``out_dir`` and returns
the JSON-serialisable result with the keys the issue names.
"""

from __future__ import annotations

import importlib

CASES: dict[str, str] = {
    "msd-certify": "rtctl.reproduce.msd_certify",
    "flight-certify": "rtctl.reproduce.flight_certify",
    "car-pwa": "rtctl.reproduce.car_pwa",
    "clutch-fill-certify": "rtctl.reproduce.clutch_fill_certify",
    "pampc-msd2": "rtctl.reproduce.pampc_msd2",
    "nepsac-flight": "rtctl.reproduce.nepsac_flight",
    "relay-pid-msd2": "rtctl.reproduce.relay_pid_msd2",
    "clutch-2l": "rtctl.reproduce.clutch_2l",
    "hydrostat-openloop": "rtctl.reproduce.hydrostat_openloop",
    "hydrostat-dnmpc": "rtctl.reproduce.hydrostat_dnmpc",
}


def load_case(name: str):
    """Import the module of case ``name``; ValueError listing the known cases otherwise."""
    if name not in CASES:
        raise ValueError(f"unknown reproduction case '{name}'; known: {', '.join(sorted(CASES))}")
    return importlib.import_module(CASES[name])
