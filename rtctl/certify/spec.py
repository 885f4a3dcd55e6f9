"""Controller spec files for ``rtctl compile`` and ``rtctl certify`` (TOML).

    [spec]         name, description, u_unit, y_unit, solver (online QP backend when the
                   controller runs as EPSAC: "daqp" (default) | "osqp" | "active_set")
    [model]        A, B, C, D, delay, Ts_s  (input-output model, eq. 2.1)
    [horizons]     N1, N2, Nu
    [cost]         penalty ("none" | "u" | "delta_u" | "increment"), lam, ref_alpha
    [constraints]  u_min, u_max, du_min, du_max, y_min, y_max
    [disturbance]  gamma (bound on an additive output disturbance, robust certificate)
    [explicit]     setpoint (fixed value) or setpoint_min/setpoint_max (set-point as a table
                   parameter), max_regions, disturbance (true: the table's parameters include
                   the disturbance estimate n(t) of the C/D model, bounded by n_min/n_max,
                   so the table is the law the online EPSAC runs; false: the nominal law)
    [operating_point] u, y: the model is incremental, y - y0 = q^-d B/A (u - u0) (an identified
                   model around an operating point). Constraints and set-points are written
                   in absolute units; the spec holds them shifted into the model's deviation
                   variables and the table records the operating point.
    [certificate]  kind = "auto" | "persistent" | "recursive", max_iter, min_radius (algorithm 6
                   drops pieces thinner than that, relative to the set's size: sound, as it
                   only removes points, and the result is verified invariant independently)

Unknown keys and wrong types are errors naming the key and the file (``ConfigError``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from rtctl.config import parse_section, read_toml
from rtctl.control.linear.epsac import Constraints, EPSACConfig, Horizons, Penalty, Solver
from rtctl.errors import ConfigError
from rtctl.control.models.iomodel import IOModelConfig


@dataclass(frozen=True)
class SpecSection:
    name: str
    description: str = ""
    u_unit: str = "1"
    y_unit: str = "1"
    solver: Solver = Solver.DAQP

    def __post_init__(self):
        if self.solver is Solver.UNCONSTRAINED:
            raise ValueError("solver 'unconstrained' cannot enforce a spec's constraints (use daqp, osqp or active_set)")
        if self.solver is Solver.DAQP:
            from rtctl.control.qp import import_daqp

            import_daqp("solver = 'daqp'")


@dataclass(frozen=True)
class CostSection:
    penalty: Penalty = Penalty.NONE
    lam: float = 0.0
    ref_alpha: float = 0.0


@dataclass(frozen=True)
class DisturbanceSection:
    gamma: float = 0.0

    def __post_init__(self):
        if self.gamma < 0:
            raise ValueError(f"gamma must be >= 0, got {self.gamma}")


@dataclass(frozen=True)
class ExplicitSection:
    setpoint: float = 0.0
    setpoint_min: float | None = None
    setpoint_max: float | None = None
    max_regions: int = 5000
    disturbance: bool = False
    n_min: float | None = None
    n_max: float | None = None

    def __post_init__(self):
        if self.disturbance and (self.n_min is None or self.n_max is None):
            raise ValueError("disturbance = true needs n_min and n_max (they bound the table's n(t) parameter)")
        if not self.disturbance and (self.n_min is not None or self.n_max is not None):
            raise ValueError("n_min/n_max bound the disturbance parameter: set disturbance = true or drop them")
        if self.disturbance and not self.n_min < self.n_max:
            raise ValueError(f"n_min = {self.n_min} must be < n_max = {self.n_max}")
        if (self.setpoint_min is None) != (self.setpoint_max is None):
            raise ValueError("give both setpoint_min and setpoint_max (set-point as a parameter) or neither")
        if self.setpoint_min is not None and not self.setpoint_min < self.setpoint_max:
            raise ValueError(f"setpoint_min = {self.setpoint_min} must be < setpoint_max = {self.setpoint_max}")
        if self.max_regions < 1:
            raise ValueError(f"max_regions must be >= 1, got {self.max_regions}")

    @property
    def setpoint_is_parameter(self) -> bool:
        return self.setpoint_min is not None


@dataclass(frozen=True)
class CertificateSection:
    kind: str = "auto"
    max_iter: int = 200
    min_radius: float = 0.0  # algorithm 6: drop S-pieces thinner than this (relative Chebyshev radius)

    def __post_init__(self):
        if self.kind not in ("auto", "persistent", "recursive"):
            raise ValueError(f"kind must be 'auto', 'persistent' or 'recursive', got {self.kind!r}")
        if not 0.0 <= self.min_radius < 1.0:
            raise ValueError(f"min_radius must be in [0, 1), got {self.min_radius}")


@dataclass(frozen=True)
class OperatingPointSection:
    u: float = 0.0
    y: float = 0.0
    note: str = ""

    @property
    def is_zero(self) -> bool:
        return self.u == 0.0 and self.y == 0.0

    def shift_constraints(self, c: Constraints) -> Constraints:
        def sh(v, d):
            return None if v is None else v - d

        return Constraints(u_min=sh(c.u_min, self.u), u_max=sh(c.u_max, self.u), du_min=c.du_min, du_max=c.du_max,
                           y_min=sh(c.y_min, self.y), y_max=sh(c.y_max, self.y))

    def shift_explicit(self, ex: "ExplicitSection") -> "ExplicitSection":
        if ex.setpoint_is_parameter:
            return dataclasses.replace(ex, setpoint_min=ex.setpoint_min - self.y, setpoint_max=ex.setpoint_max - self.y)
        return dataclasses.replace(ex, setpoint=ex.setpoint - self.y)


@dataclass(frozen=True)
class ControllerSpec:
    file: str
    spec: SpecSection
    model: IOModelConfig
    horizons: Horizons
    cost: CostSection
    constraints: Constraints
    disturbance: DisturbanceSection
    explicit: ExplicitSection
    certificate: CertificateSection
    operating_point: OperatingPointSection = field(default_factory=OperatingPointSection)

    def io_model(self):
        return self.model.build(self.spec.u_unit, self.spec.y_unit)

    def epsac_config(self) -> EPSACConfig:
        return EPSACConfig(
            horizons=self.horizons, penalty=self.cost.penalty, lam=self.cost.lam, ref_alpha=self.cost.ref_alpha,
            constraints=self.constraints, solver=self.spec.solver,
        )


_SECTIONS = {
    "spec": SpecSection, "model": IOModelConfig, "horizons": Horizons, "cost": CostSection,
    "constraints": Constraints, "disturbance": DisturbanceSection, "explicit": ExplicitSection,
    "certificate": CertificateSection, "operating_point": OperatingPointSection,
}
_REQUIRED = ("spec", "model", "horizons", "constraints")


def load_spec(path: str | Path) -> ControllerSpec:
    data, file = read_toml(path, "spec")
    unknown = [k for k in data if k not in _SECTIONS]
    if unknown:
        raise ConfigError(f"unknown section (known: {', '.join(_SECTIONS)})", file=file, key=unknown[0])
    for k in _REQUIRED:
        if k not in data:
            raise ConfigError(f"missing [{k}] table", file=file, key=k)
    parsed = {k: parse_section(cls, data.get(k, {}), file=file, key=k) for k, cls in _SECTIONS.items()}
    op = parsed["operating_point"]
    if not op.is_zero:  # everything below works in the model's deviation variables
        try:
            parsed["constraints"] = op.shift_constraints(parsed["constraints"])
            parsed["explicit"] = op.shift_explicit(parsed["explicit"])
        except ValueError as exc:
            raise ConfigError(str(exc), file=file, key="operating_point") from None
    spec = ControllerSpec(file=file, **parsed)
    try:
        spec.io_model()
        spec.epsac_config()
    except ValueError as exc:
        raise ConfigError(str(exc), file=file) from None
    return spec
