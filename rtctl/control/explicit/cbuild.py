"""Build generated table C code with the machine's gcc and call it through ctypes.

Offline/verification tooling (not real-time safe): ``build_shared`` compiles a generated
``.c`` (plus an optional timing driver that times the evaluation inside C) into a shared
library; ``CTable`` wraps it. The same C file is what goes to an ECU; here it is compiled
with ``-std=c99 -O2 -ffp-contract=off`` (no fused multiply-add, so double results are the
same operations as the Python code and the generic evaluator) and never ``-ffast-math``.
"""

from __future__ import annotations

import ctypes
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

from rtctl.control.explicit.codegen import read_generated
from rtctl.errors import ModelError, RtctlError

CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-shared", "-Wall", "-Werror")


class CBuildError(RtctlError, ValueError):
    """gcc is missing or the generated C does not compile (names the file)."""


_BENCH_DRIVER = r"""
/* rtctl timing driver: times PREFIX_evaluate inside C (clock_gettime, CLOCK_MONOTONIC). */
#define _POSIX_C_SOURCE 199309L
#include <time.h>
#include "HEADER"

static long long now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long long)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

/* Evaluate every point once (results out), then for each point time `reps` back-to-back
   evaluations and store the mean ns per evaluation; also the mean ns per evaluation of
   `sweeps` sweeps over all points in order (returned). */
volatile int PREFIX_bench_sink;

double PREFIX_bench(const PREFIX_real *thetas, int n_points, int reps, int sweeps,
                    double *ns_per_eval, PREFIX_real *u_out, int *regions, int *certified)
{
    int i, k, c, sink = 0;
    double sweep_ns;
    PREFIX_real u[UPREFIX_N_INPUTS];
    for (i = 0; i < n_points; ++i)
        regions[i] = PREFIX_evaluate(thetas + (long)i * UPREFIX_N_PARAMS, u_out + (long)i * UPREFIX_N_INPUTS, &certified[i]);
    for (i = 0; i < n_points; ++i) {
        const PREFIX_real *th = thetas + (long)i * UPREFIX_N_PARAMS;
        long long t0 = now_ns();
        for (k = 0; k < reps; ++k)
            sink += PREFIX_evaluate(th, u, &c);
        ns_per_eval[i] = (double)(now_ns() - t0) / reps;
    }
    {
        long long t0 = now_ns();
        for (k = 0; k < sweeps; ++k)
            for (i = 0; i < n_points; ++i)
                sink += PREFIX_evaluate(thetas + (long)i * UPREFIX_N_PARAMS, u, &c);
        sweep_ns = (double)(now_ns() - t0) / ((double)sweeps * n_points);
    }
    PREFIX_bench_sink = sink;
    return sweep_ns;
}
"""


def find_gcc() -> str:
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        raise CBuildError("no C compiler (gcc) on PATH: the C export needs one to be built here")
    return gcc


def _prefix_of(c_path: Path) -> str:
    m = re.search(r"^int (\w+)_evaluate\(", c_path.read_text(), re.M)
    if m is None:
        raise CBuildError(f"{c_path}: no <prefix>_evaluate function (not generated table code?)")
    return m.group(1)


def build_shared(c_path: str | os.PathLike, out_dir: str | os.PathLike, *, with_bench: bool = False) -> Path:
    """Compile ``c_path`` (and the timing driver if asked) into ``out_dir``/lib<stem>.so."""
    c_path = Path(c_path)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    prefix = _prefix_of(c_path)
    sources = [str(c_path)]
    if with_bench:
        drv = out_dir / f"{prefix}_bench.c"
        drv.write_text(_BENCH_DRIVER.replace("UPREFIX", prefix.upper()).replace("PREFIX", prefix).replace("HEADER", c_path.with_suffix(".h").name))
        sources.append(str(drv))
    lib = out_dir / f"lib{c_path.stem}{'_bench' if with_bench else ''}.so"
    cmd = [find_gcc(), *CFLAGS, f"-I{c_path.parent}", "-o", str(lib), *sources, "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise CBuildError(f"{c_path}: gcc failed ({' '.join(cmd)}):\n{proc.stderr.strip()[:2000]}")
    return lib


class CTable:
    """ctypes wrapper of a compiled generated table (``evaluate`` per call, ``bench`` in C)."""

    def __init__(self, lib_path: str | os.PathLike, c_path: str | os.PathLike):
        c_path = Path(c_path)
        info = read_generated(c_path)
        h = c_path.with_suffix(".h").read_text()
        self.prefix = _prefix_of(c_path)
        P = self.prefix.upper()
        self.n_params = int(re.search(rf"#define {P}_N_PARAMS (\d+)", h).group(1))
        self.n_inputs = int(re.search(rf"#define {P}_N_INPUTS (\d+)", h).group(1))
        self.real = info.real or "double"
        self.ctype = ctypes.c_double if self.real == "double" else ctypes.c_float
        self.dtype = np.float64 if self.real == "double" else np.float32
        self.lib = ctypes.CDLL(str(lib_path))
        fn = getattr(self.lib, f"{self.prefix}_evaluate")
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.POINTER(self.ctype), ctypes.POINTER(self.ctype), ctypes.POINTER(ctypes.c_int)]
        self._fn = fn
        sha = getattr(self.lib, f"{self.prefix}_content_sha256")
        sha.restype = ctypes.c_char_p
        self.content_sha256 = sha().decode()
        self._theta = (self.ctype * self.n_params)()
        self._u = (self.ctype * self.n_inputs)()
        self._cert = ctypes.c_int(0)
        self._cert_ref = ctypes.byref(self._cert)

    def evaluate_raw(self, theta) -> tuple[tuple[float, ...], int, bool]:
        """One call through ctypes (θ copied into a preallocated C array)."""
        buf = self._theta
        for j in range(self.n_params):
            buf[j] = theta[j]
        r = self._fn(buf, self._u, self._cert_ref)
        return tuple(self._u), r, bool(self._cert.value)

    def bench(self, thetas: np.ndarray, reps: int = 50, sweeps: int = 20) -> dict:
        """Time the evaluation inside C; also returns the C results for every point."""
        fn = getattr(self.lib, f"{self.prefix}_bench", None)
        if fn is None:
            raise ModelError("this library was built without the timing driver (build_shared(with_bench=True))")
        T = np.ascontiguousarray(thetas, dtype=self.dtype)
        n = T.shape[0]
        ns = np.zeros(n)
        u = np.zeros((n, self.n_inputs), dtype=self.dtype)
        reg = np.zeros(n, dtype=np.intc)
        cert = np.zeros(n, dtype=np.intc)
        P = ctypes.POINTER
        fn.restype = ctypes.c_double
        fn.argtypes = [P(self.ctype), ctypes.c_int, ctypes.c_int, ctypes.c_int, P(ctypes.c_double), P(self.ctype),
                       P(ctypes.c_int), P(ctypes.c_int)]
        sweep_ns = fn(T.ctypes.data_as(P(self.ctype)), n, reps, sweeps, ns.ctypes.data_as(P(ctypes.c_double)),
                      u.ctypes.data_as(P(self.ctype)), reg.ctypes.data_as(P(ctypes.c_int)), cert.ctypes.data_as(P(ctypes.c_int)))
        return {"ns_per_eval": ns, "sweep_ns_per_eval": float(sweep_ns), "u": u.astype(float), "region": reg.astype(int),
                "certified": cert.astype(bool)}
