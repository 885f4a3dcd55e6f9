"""Generated straight-line simulation of a polynomial NARX over a NEPSAC horizon (issue 17 item 5).

NEPSAC simulates the base trajectory and Nu perturbed ones over N2 samples at every iteration
(:meth:`rtctl.control.models.nonlinear_model.NonlinearModel.simulate`, a batch). For the slip loop
(N2 = 5, Nu + 1 = 5 trajectories, 16 monomials) the generic path spends its time in numpy call
overhead on 5-element arrays: stacking the lags, gathering the monomials' factors, one
matrix-vector product per sample. :func:`compile_horizon` generates one Python function for
the model's monomials (each monomial's product written out, common powers of y(k) computed
once) and runs it on floats, trajectory by trajectory: the same polynomial, evaluated in a
different order of the floating-point sums, so the predictions agree with the generic path to
rounding (tests/test_slip_fast_path.py).

:class:`CompiledNARXModel` is a :class:`~rtctl.control.models.nonlinear_model.NonlinearModel` that
wraps the generic model (``advance``/``output`` delegate to it, so NEPSAC's state update is
unchanged) and replaces only :meth:`simulate`.
"""

from __future__ import annotations

import numpy as np

from rtctl.control.models.nonlinear_model import NonlinearModel
from rtctl.control.ident.poly_narx import PolyNARX
from rtctl.errors import ModelError


def _poly_source(narx: PolyNARX) -> tuple[str, list[str]]:
    """Python expression of y(k+1) in the variables v0..v{n-1} (floats) and its power lines."""
    E = narx.exponents
    n = E.shape[1]
    powers: dict[tuple[int, int], str] = {}
    lines = []
    terms = []
    for t, e in enumerate(E):
        factors = []
        for i in range(n):
            p = int(e[i])
            if p == 0:
                continue
            if p == 1:
                factors.append(f"v{i}")
            else:
                key = (i, p)
                if key not in powers:
                    powers[key] = f"v{i}_{p}"
                    lines.append(f"v{i}_{p} = " + " * ".join([f"v{i}"] * p))
                factors.append(powers[key])
        coef = repr(float(narx.theta[t]))
        terms.append(coef if not factors else coef + " * " + " * ".join(factors))
    return " + ".join(terms) if terms else "0.0", lines


def compile_horizon(narx: PolyNARX, n_u_model: int, input_delay: int):
    """``sim(x0, U) -> Y``: the model's free run for every row of U (B, N) from state x0.

    State x0 = [y(t), .., y(t−n_y+1), u(t−1), .., u(t−n_u_model+1)] (the NARX shift register of
    :func:`~rtctl.control.models.nonlinear_model.narx_model`); the NARX sees the model's input lags
    ``input_delay`` .. ``input_delay + n_u − 1`` (1 = one more sample of transport delay, LET).
    """
    n_y, n_u = narx.n_y, narx.n_u
    if input_delay < 0 or input_delay + n_u > n_u_model:
        raise ModelError(f"compiled NARX: {n_u} input lags from {input_delay} do not fit in {n_u_model}")
    expr, pow_lines = _poly_source(narx)
    uc, us = float(narx.u_center), float(narx.u_scale)
    ys = [f"y{i}" for i in range(n_y)]
    ul = [f"u{j}" for j in range(n_u_model)]  # u0 = u(k), u1 = u(k-1), ...
    src = ["def sim_one(x0, urow):"]
    src.append(f"    {', '.join(ys)}{',' if n_y == 1 else ''} = " + ", ".join(f"x0[{i}]" for i in range(n_y)))
    if n_u_model > 1:
        src.append(f"    {', '.join(ul[1:])}{',' if n_u_model == 2 else ''} = "
                   + ", ".join(f"(x0[{n_y + j}] - {uc!r}) / {us!r}" for j in range(n_u_model - 1)))
    src.append("    out = []")
    src.append("    for uk in urow:")
    src.append(f"        u0 = (uk - {uc!r}) / {us!r}")
    for i in range(n_y):
        src.append(f"        v{i} = y{i}")
    for j in range(n_u):
        src.append(f"        v{n_y + j} = u{input_delay + j}")
    for line in pow_lines:
        src.append("        " + line)
    src.append(f"        yn = {expr}")
    src.append("        out.append(yn)")
    if n_y > 1:
        src.append(f"        {', '.join(ys)} = yn, {', '.join(ys[:-1])}{',' if n_y == 2 else ''}")
    else:
        src.append("        y0 = yn")
    if n_u_model > 1:
        src.append(f"        {', '.join(ul[1:])}{',' if n_u_model == 2 else ''} = {', '.join(ul[:-1])}{',' if n_u_model == 2 else ''}")
    src.append("    return out")
    code = "\n".join(src)
    ns: dict = {}
    exec(compile(code, f"<compiled NARX {narx.n_y}/{narx.n_u}>", "exec"), ns)  # noqa: S102 - our own generated code
    sim_one = ns["sim_one"]

    def sim(x0, U):
        x = [float(v) for v in np.asarray(x0, dtype=float).ravel()]
        return np.array([sim_one(x, row) for row in np.asarray(U, dtype=float).tolist()])

    sim.source = code
    return sim


class CompiledNARXModel(NonlinearModel):
    """A NARX prediction model whose horizon simulation is generated code (module docstring)."""

    def __init__(self, base: NonlinearModel, narx: PolyNARX, input_delay: int):
        if not isinstance(base, NonlinearModel):
            raise ModelError(f"compiled NARX: base must be a NonlinearModel, got {type(base).__name__}")
        self.base = base
        for k in ("n_states", "Ts_s", "x0", "params", "vectorized", "u_unit", "y_unit"):
            setattr(self, k, getattr(base, k))
        self.name = f"{base.name}_compiled"
        n_u_model = base.n_states - narx.n_y + 1
        self._sim = compile_horizon(narx, n_u_model, input_delay)

    def _step_batch(self, t, X, u):
        return self.base._step_batch(t, X, u)

    def _output_batch(self, t, X):
        return self.base._output_batch(t, X)

    def simulate(self, t0: float, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        U = np.asarray(U, dtype=float)
        single = U.ndim == 1
        Y = self._sim(x0, U[None, :] if single else U)
        return Y[0] if single else Y
