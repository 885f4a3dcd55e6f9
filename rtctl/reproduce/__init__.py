"""Thesis reproductions run by ``rtctl reproduce CASE``.

Each case lives in its own module with a function ``run(out_dir: pathlib.Path,
progress: Callable[[str], None]) -> dict`` that writes its plots into ``out_dir`` and returns
the JSON-serialisable result with the keys the issue names. This package holds the thesis's
generic examples; an application registers its own cases (:mod:`rtctl.registry`).
"""

from __future__ import annotations

from rtctl.registry import NameTable

CASES: NameTable = NameTable("reproduction case", {
    "msd-certify": "rtctl.reproduce.msd_certify",
    "flight-certify": "rtctl.reproduce.flight_certify",
    "car-pwa": "rtctl.reproduce.car_pwa",
    "pampc-msd2": "rtctl.reproduce.pampc_msd2",
    "nepsac-flight": "rtctl.reproduce.nepsac_flight",
    "relay-pid-msd2": "rtctl.reproduce.relay_pid_msd2",
}, "REPRODUCE_CASES")


def load_case(name: str):
    """The module of case ``name``; ValueError listing the known cases otherwise."""
    if name not in CASES:
        raise ValueError(CASES.unknown(name))
    return CASES[name]
