"""The benchmarks behind ``rtctl bench NAME`` (installed with the package).

Each is a module with ``main(argv) -> int``; an application registers its own
(:mod:`rtctl.registry`). Figures are medians and ratios measured side by side in one run.
"""

from __future__ import annotations

from rtctl.registry import NameTable

BENCHES: NameTable = NameTable("benchmark", {
    "wakeup": "rtctl.bench.wakeup",
    "preemption": "rtctl.bench.preemption",
    "table": "rtctl.bench.table",
    "pampc": "rtctl.bench.pampc",
    "nepsac": "rtctl.bench.nepsac",
    "polytope": "rtctl.bench.polytope",
    "recording": "rtctl.bench.recording",
    "can": "rtctl.bench.can",
    "can-lockstep": "rtctl.bench.can_lockstep",
    "rig": "rtctl.bench.rig",
    "io-gil": "rtctl.bench.io_gil",
    "qp": "rtctl.bench.qp",
    "epsac": "rtctl.bench.epsac",
    "campaign": "rtctl.bench.campaign",
    "core": "rtctl.bench.core",
    "codec": "rtctl.bench.codec",
}, "BENCHES")
