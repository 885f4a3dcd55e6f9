"""Controller spec files for ``rtctl compile`` and ``rtctl certify`` (TOML).

    [spec]         name, description
    [model]        A, B, C, D, delay, Ts_s  (input-output model, eq. 2.1)
    [horizons]     N1, N2, Nu
    [cost]         penalty ("none" | "u" | "delta_u" | "increment"), lam, ref_alpha
    [constraints]  u_min, u_max, du_min, du_max, y_min, y_max
    [disturbance]  gamma (bound on an additive output disturbance, robust certificate)
    [explicit]     setpoint (fixed value) or setpoint_min/setpoint_max (set-point as a table
                   parameter), max_regions, disturbance (true: the table's parameters include
                   the disturbance estimate n(t) of the C/D model, bounded by n_min/n_max,
                   so the table is the law the online EPSAC runs; false: the nominal law)
    [certificate]  kind = "auto" | "persistent" | "recursive", max_iter

Unknown keys and wrong types are errors naming the key and the file (``ConfigError``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from rtctl.config import parse_section, read_toml
from rtctl.control.epsac import Constraints, EPSACConfig, Horizons, Penalty
from rtctl.errors import ConfigError
from rtctl.tasklib.epsac_task import IOModelConfig


@dataclass(frozen=True)
class SpecSection:
    name: str
    description: str = ""
    u_unit: str = "1"
    y_unit: str = "1"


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

    def __post_init__(self):
        if self.kind not in ("auto", "persistent", "recursive"):
            raise ValueError(f"kind must be 'auto', 'persistent' or 'recursive', got {self.kind!r}")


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

    def io_model(self):
        return self.model.build(self.spec.u_unit, self.spec.y_unit)

    def epsac_config(self) -> EPSACConfig:
        return EPSACConfig(
            horizons=self.horizons, penalty=self.cost.penalty, lam=self.cost.lam, ref_alpha=self.cost.ref_alpha,
            constraints=self.constraints,
        )


_SECTIONS = {
    "spec": SpecSection, "model": IOModelConfig, "horizons": Horizons, "cost": CostSection,
    "constraints": Constraints, "disturbance": DisturbanceSection, "explicit": ExplicitSection,
    "certificate": CertificateSection,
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
    spec = ControllerSpec(file=file, **parsed)
    try:
        spec.io_model()
        spec.epsac_config()
    except ValueError as exc:
        raise ConfigError(str(exc), file=file) from None
    return spec
