"""Plant types a scenario can name (``[[plant]] model = "..."``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from plants.base import Plant
from plants.msd import MSDContinuous, MSDDiscrete, MSDParams, TwoMassMSD, TwoMassParams
from rtctl.errors import ModelError


def _params(cls, params: dict[str, Any], plant: str):
    import dataclasses

    names = {f.name for f in dataclasses.fields(cls)}
    bad = [k for k in params if k not in names]
    if bad:
        raise ModelError(f"plant '{plant}': unknown parameter params.{bad[0]} (known: {', '.join(sorted(names))})")
    for k, v in params.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ModelError(f"plant '{plant}': parameter params.{k} must be a number, got {v!r}")
    return cls(**{k: float(v) for k, v in params.items()})


def _msd_discrete(params: dict, name: str) -> Plant:
    allowed = {"y0_mm"}
    bad = [k for k in params if k not in allowed]
    if bad:
        raise ModelError(f"plant '{name}': unknown parameter params.{bad[0]} (known: y0_mm)")
    return MSDDiscrete(**{k: float(v) for k, v in params.items()})


def _msd_continuous(params: dict, name: str) -> Plant:
    p = dict(params)
    dt = float(p.pop("dt_s", 1e-3))
    return MSDContinuous(_params(MSDParams, p, name), dt_s=dt)


def _two_mass(params: dict, name: str) -> Plant:
    p = dict(params)
    dt = float(p.pop("dt_s", 1e-3))
    return TwoMassMSD(_params(TwoMassParams, p, name), dt_s=dt)


def _car(params: dict, name: str) -> Plant:
    from plants.car_pwa import CarOnHill, CarParams

    p = dict(params)
    kw = {k: float(p.pop(k)) for k in ("y0_m", "v0_m_s", "dt_s") if k in p}
    return CarOnHill(_params(CarParams, p, name), **kw)


def _aircraft(params: dict, name: str) -> Plant:
    from plants.aircraft import Aircraft, AircraftParams

    p = dict(params)
    kw = {k: float(p.pop(k)) for k in ("dt_s",) if k in p}
    return Aircraft(_params(AircraftParams, p, name), **kw)


def _wet_clutch(params: dict, name: str) -> Plant:
    """Typed parameters of :class:`plants.clutch.ClutchParams`: unknown keys rejected, integers
    where the field is an integer (``noise_seed``, ``n_surfaces``, ...), numbers elsewhere."""
    import dataclasses

    from plants.clutch import ClutchParams, WetClutch

    flds = {f.name: f for f in dataclasses.fields(ClutchParams)}
    bad = [k for k in params if k not in flds]
    if bad:
        raise ModelError(f"plant '{name}': unknown parameter params.{bad[0]} (known: {', '.join(sorted(flds))})")
    kw = {}
    for k, v in params.items():
        if flds[k].type in ("int", int):
            if isinstance(v, bool) or not isinstance(v, int):
                raise ModelError(f"plant '{name}': parameter params.{k} must be an integer, got {v!r}")
            kw[k] = v
        else:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ModelError(f"plant '{name}': parameter params.{k} must be a number, got {v!r}")
            kw[k] = float(v)
    try:
        return WetClutch(ClutchParams(**kw))
    except ModelError as exc:
        raise ModelError(f"plant '{name}': {exc}") from None


def _hydrostat(params: dict, name: str) -> Plant:
    from plants.hydrostat import Hydrostat, HydrostatParams

    p = dict(params)
    prefix = p.pop("signal_prefix", "hydro")
    if not isinstance(prefix, str) or not prefix.isidentifier():
        raise ModelError(f"plant '{name}': params.signal_prefix must be an identifier, got {prefix!r}")
    seed = p.pop("noise_seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ModelError(f"plant '{name}': params.noise_seed must be an integer, got {seed!r}")
    kw = {}
    for k in ("dt_s", "stroke1_init_pct", "stroke2_init_pct", "load1_init_Nm", "load2_init_Nm"):
        if k in p:
            v = p.pop(k)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ModelError(f"plant '{name}': parameter params.{k} must be a number, got {v!r}")
            kw[k] = float(v)
    try:
        hp = _params(HydrostatParams, p, name)
    except ModelError as exc:
        if "unknown parameter" in str(exc):
            raise ModelError(f"{exc}, signal_prefix, noise_seed, dt_s, stroke1_init_pct, stroke2_init_pct, "
                             "load1_init_Nm, load2_init_Nm") from None
        raise
    return Hydrostat(hp, prefix=prefix, noise_seed=seed, **kw)


@dataclass(frozen=True)
class PlantType:
    build: Callable[[dict, str], Plant]
    summary: str
    dbc: str | None = None  # the DBC file (drivers/dbc) its ECU speaks; None: generated float32 frames


PLANT_TYPES: dict[str, PlantType] = {
    "msd_discrete": PlantType(_msd_discrete, "mass-spring-damper, identified discrete model (3.25), Ts = 10 ms", "msd_ecu.dbc"),
    "msd_continuous": PlantType(_msd_continuous, "mass-spring-damper m ÿ + c ẏ + k y = F (3.24), exact ZOH", "msd_fast_ecu.dbc"),
    "two_mass_msd": PlantType(_two_mass, "2-mass non-collocated MSD with motor gain (4.8-4.14)", "msd2_ecu.dbc"),
    "car_on_hill": PlantType(_car, "car on the PWA hill (5.14, 5.17), RK4 with the true slope"),
    "aircraft": PlantType(_aircraft, "longitudinal aircraft (3.31-3.36), RK4"),
    "wet_clutch": PlantType(_wet_clutch, "wet clutch: servo valve, fill, drag, friction, lock-up, 40/70 C (5.7), 1 ms", "clutch_ecu.dbc"),
    "hydrostat": PlantType(_hydrostat, "pump-controlled two-motor hydrostatic drivetrain (6.24-6.27), RK4", "hydrostat_ecu.dbc"),
}


def plant_dbc(model: str) -> str | None:
    """The DBC file name of ``model``'s ECU (None: generated frames, or not a registered model)."""
    pt = PLANT_TYPES.get(model)
    return pt.dbc if pt else None


def plant_dbc_files() -> frozenset[str]:
    """Every DBC file that some plant's ECU speaks."""
    return frozenset(pt.dbc for pt in PLANT_TYPES.values() if pt.dbc)


def generated_frame_index(model: str) -> int:
    """Where ``model``'s generated frames sit among the registered plants without a DBC file (name
    order; a model not registered goes in its sorted place), so their identifiers are stable."""
    models = sorted({*(m for m, pt in PLANT_TYPES.items() if not pt.dbc), model})
    return models.index(model)


def plant_frames(model: str, inputs, outputs, period_s: float):
    """The frames of ``model``'s ECU: its DBC file, or generated float32 frames (drivers.dbc_gen),
    checked to carry every input (:func:`drivers.frames.check_plant_frames`)."""
    from drivers.frames import check_plant_frames, load_dbc

    dbc = plant_dbc(model)
    if dbc:
        fs = load_dbc(dbc)
    else:
        from drivers.dbc_gen import generated_frames

        fs = generated_frames(model, inputs, outputs, period_s, generated_frame_index(model))
    return check_plant_frames(model, fs, inputs, outputs)


def generated_dbc_text(model: str, inputs, outputs, period_s: float) -> str:
    """The DBC text of ``model``'s generated frames (``rtctl plant MODEL --dump-dbc``)."""
    from drivers.dbc_gen import generated_dbc_text as text

    return text(model, inputs, outputs, period_s, generated_frame_index(model))
