"""Campaign files (TOML): a base scenario, what varies, what to measure, when to stop.

::

    [campaign]   name, scenario (an embedded scenario's name or a file, relative to this
                 file), description, output_dir = "runs/campaigns", table_format = "csv" | "parquet"
    [fixed]      "<path>" = value ...        set in every case (not a varied parameter)
    [[param]]    path, and one of: values = [...] | range = {start, stop, num|step} |
                 dist = {kind, ...}          (see rtctl.campaign.sampling)
    [draws]      n, seed, method = "random" | "lhs"   (needed when a param has a dist)
    [[case]]     "<path>" = value ...        an explicit list of cases
    [[metric]]   name, kind, worst = "high" | "low" | "none", kind keys (rtctl.campaign.metrics)
    [stop]       rule = "all" | "budget"; max_cases, max_wall_s (budget); max_failed (any rule)
    [summary]    worst_n = 5, rank_by = [column, ...], plots = true

Cases are the product of the explicit list (or one case if there is none), the grid of the
``values``/``range`` parameters (first parameter slowest) and the ``n`` draws of the ``dist``
parameters, in that order; ``case`` numbers follow it. Paths are described in
:mod:`rtctl.campaign.paths`. Every case is validated as a scenario before anything runs; an
error names the campaign file and the key (``param[1].range``, ``draws.seed``, ...).

A case is addressed by ``case_id``: the SHA-256 of its resolved scenario data, the contents
of the files that data names and the code version (:mod:`rtctl.campaign.version`).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from rtctl.campaign.metrics import METRIC_KINDS, MetricSpec, scenario_info
from rtctl.campaign.paths import ParamPath, resolve_path, set_value, with_values
from rtctl.campaign.sampling import DistSpec, DrawsSpec, RangeSpec, draw_values, range_values
from rtctl.campaign.version import code_version
from rtctl.config import parse_section, read_toml
from rtctl.errors import ConfigError
from rtctl.rig.scenario import Scenario, parse_scenario

__all__ = ["Campaign", "Case", "VariedParam", "load_campaign", "find_campaign", "find_scenario", "embedded_campaigns"]

TOP_KEYS = ("campaign", "fixed", "param", "draws", "case", "metric", "stop", "summary")
TABLE_FORMATS = ("csv", "parquet")


@dataclass(frozen=True)
class CampaignSection:
    name: str
    scenario: str
    description: str = ""
    output_dir: str = "runs/campaigns"
    table_format: str = "csv"

    def __post_init__(self):
        if self.table_format not in TABLE_FORMATS:
            raise ValueError(f"table_format must be one of {', '.join(TABLE_FORMATS)}, got {self.table_format!r}")
        if not self.name or "/" in self.name or self.name.startswith("."):
            raise ValueError(f"name must be a plain directory name, got {self.name!r}")


@dataclass(frozen=True)
class ParamSection:
    path: str
    values: list[Any] | None = None
    range: dict[str, Any] | None = None  # parsed as RangeSpec (errors keep its own key)
    dist: dict[str, Any] | None = None  # parsed as DistSpec


@dataclass(frozen=True)
class StopSection:
    rule: str = "all"
    max_cases: int | None = None
    max_wall_s: float | None = None
    max_failed: int | None = None

    def __post_init__(self):
        if self.rule not in ("all", "budget"):
            raise ValueError(f"rule must be 'all' or 'budget', got {self.rule!r}")
        if self.rule == "budget" and self.max_cases is None and self.max_wall_s is None:
            raise ValueError("a budget needs max_cases, max_wall_s or both")
        if self.rule == "all" and (self.max_cases is not None or self.max_wall_s is not None):
            raise ValueError("max_cases / max_wall_s are a budget: set rule = \"budget\"")
        if self.max_cases is not None and self.max_cases < 1:
            raise ValueError(f"max_cases must be >= 1, got {self.max_cases}")
        if self.max_wall_s is not None and not self.max_wall_s > 0:
            raise ValueError(f"max_wall_s must be > 0, got {self.max_wall_s}")
        if self.max_failed is not None and self.max_failed < 1:
            raise ValueError(f"max_failed must be >= 1, got {self.max_failed}")


@dataclass(frozen=True)
class SummarySection:
    worst_n: int = 5
    rank_by: list[str] = field(default_factory=list)
    plots: bool = True

    def __post_init__(self):
        if self.worst_n < 0:
            raise ValueError(f"worst_n must be >= 0, got {self.worst_n}")


@dataclass(frozen=True)
class MetricCommon:
    name: str
    kind: str
    worst: str = "high"


@dataclass(frozen=True)
class VariedParam:
    path: ParamPath
    how: str  # "list" | "grid" | "draw" | "case"
    key: str  # campaign key that defines it, e.g. "param[1]"


@dataclass(frozen=True)
class Case:
    index: int
    case_id: str
    values: dict[str, Any]  # path text -> value, for the varied parameters this case sets
    scenario: dict  # resolved scenario data


@dataclass
class Campaign:
    file: str
    section: CampaignSection
    scenario_file: str  # the base scenario file
    base: dict  # base scenario data with [fixed] applied and the simulated clock
    params: list[VariedParam]
    cases: list[Case]
    metrics: list[MetricSpec]
    stop: StopSection
    summary: SummarySection
    code_version: str

    @property
    def name(self) -> str:
        return self.section.name

    @property
    def metric_columns(self) -> list[str]:
        return [c for m in self.metrics for c in m.columns]

    @property
    def param_columns(self) -> list[str]:
        return [p.path.text for p in self.params]


# -- finding files by name ---------------------------------------------------------------
def _embedded(folder: str) -> list[Path]:
    d = Path(str(resources.files("rtctl") / folder))
    return sorted(d.glob("*.toml")) if d.is_dir() else []


def embedded_campaigns() -> dict[str, Path]:
    """Shipped campaigns by name (file stem with '_' written as '-')."""
    return {p.stem.replace("_", "-"): p for p in _embedded("campaigns")}


def _by_name(name: str, folder: str, what: str) -> Path:
    files = _embedded(folder)
    norm = name.replace("_", "-")
    for p in files:
        if p.stem.replace("_", "-") == norm:
            return p
    for p in files:  # the [scenario]/[campaign] name inside the file
        try:
            data, _ = read_toml(p, what)
        except ConfigError:
            continue
        if str(data.get(what, {}).get("name", "")).replace("_", "-") == norm:
            return p
    known = ", ".join(p.stem.replace("_", "-") for p in files) or "none"
    raise ConfigError(f"no {what} file '{name}' and no embedded {what} of that name (embedded: {known})")


def find_campaign(name_or_path: str) -> Path:
    """A campaign file, or the embedded campaign of that name (like the default scenario)."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    if p.suffix == ".toml" or "/" in name_or_path:
        raise ConfigError("campaign file not found", file=str(p))
    return _by_name(name_or_path, "campaigns", "campaign")


def find_scenario(name_or_path: str, relative_to: Path) -> Path:
    """A scenario file (relative to the campaign file, then to the working directory) or an
    embedded scenario by name."""
    for p in (relative_to / name_or_path, Path(name_or_path)):
        if p.is_file():
            return p
    if name_or_path.endswith(".toml") or "/" in name_or_path:
        raise ValueError(f"scenario file '{name_or_path}' not found (looked in {relative_to} and the working directory)")
    return _by_name(name_or_path, "scenarios", "scenario")


# -- content address ---------------------------------------------------------------------
def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True, default=str)


def _referenced_files(data: Any, base_dir: Path, cache: dict[Path, str] | None = None) -> dict[str, str]:
    """SHA-256 of every existing file a string value of the scenario names (tables, DBCs...);
    ``cache`` (path -> digest) spares re-reading the same file for every case of a campaign."""
    out: dict[str, str] = {}
    cache = {} if cache is None else cache

    def walk(x: Any) -> None:
        if isinstance(x, dict):
            for v in x.values():
                walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)
        elif isinstance(x, str) and ("/" in x or "." in x) and len(x) < 4096 and "[" not in x:
            for p in (base_dir / x, Path(x)):
                try:
                    if p.is_file():
                        key = p.resolve()
                        if key not in cache:
                            cache[key] = hashlib.sha256(p.read_bytes()).hexdigest()
                        out[x] = cache[key]
                        return
                except OSError:
                    return

    walk(data)
    return out


def case_address(scenario: dict, base_dir: Path, version: str, file_cache: dict[Path, str] | None = None) -> str:
    blob = _canonical({"scenario": scenario, "files": _referenced_files(scenario, base_dir, file_cache), "code": version})
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# -- loading -----------------------------------------------------------------------------
def _table(data: dict, key: str, file: str) -> dict:
    v = data.get(key, {})
    if not isinstance(v, dict):
        raise ConfigError("must be a table", file=file, key=key)
    return v


def _tables(data: dict, key: str, file: str) -> list[dict]:
    v = data.get(key, [])
    if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
        raise ConfigError(f"must be an array of tables ([[{key}]])", file=file, key=key)
    return v


def _path(text: Any, raw: dict, file: str, key: str) -> ParamPath:
    if not isinstance(text, str):
        raise ConfigError(f"expected a path string, got {text!r}", file=file, key=key)
    try:
        return resolve_path(text, raw)
    except ValueError as exc:
        raise ConfigError(str(exc), file=file, key=key) from None


def _check_scenario(data: dict, label: str, file: str, key: str, what: str) -> Scenario:
    try:
        return parse_scenario(data, label)
    except ConfigError as exc:
        raise ConfigError(f"{what} is rejected by the scenario: {exc}", file=file, key=key) from None


def load_campaign(path: str | Path, *, limit: int | None = None) -> Campaign:
    """Parse and validate a campaign file; every case is checked as a scenario."""
    path = find_campaign(str(path))
    data, file = read_toml(path, "campaign")
    unknown = [k for k in data if k not in TOP_KEYS]
    if unknown:
        raise ConfigError(f"unknown top-level key (known: {', '.join(TOP_KEYS)})", file=file, key=unknown[0])
    if "campaign" not in data:
        raise ConfigError("missing [campaign] table", file=file, key="campaign")
    sec = parse_section(CampaignSection, _table(data, "campaign", file), file=file, key="campaign")
    try:
        scen_path = find_scenario(sec.scenario, path.parent)
    except ValueError as exc:
        raise ConfigError(str(exc), file=file, key="campaign.scenario") from None
    base_raw, scen_file = read_toml(scen_path, "scenario")
    base_raw.setdefault("scenario", {})
    if isinstance(base_raw["scenario"], dict):
        base_raw["scenario"]["clock"] = "sim"
    _check_scenario(base_raw, scen_file, file, "campaign.scenario", f"base scenario {scen_file}")

    # [fixed]
    fixed = _table(data, "fixed", file)
    fixed_paths = []
    for text, value in fixed.items():
        key = f'fixed."{text}"'
        p = _path(text, base_raw, file, key)
        fixed_paths.append(p)
        set_value(base_raw, p, value)
        _check_scenario(base_raw, scen_file, file, key, f"value {value!r}")
    base_scen = parse_scenario(base_raw, scen_file)

    # [[param]], [draws], [[case]]
    params: list[VariedParam] = []
    grid_axes: list[tuple[ParamPath, list[Any], str]] = []
    dists: list[tuple[ParamPath, DistSpec, str]] = []
    seen: dict[tuple, str] = {tuple(p.address): f'fixed."{p.text}"' for p in fixed_paths}
    for i, t in enumerate(_tables(data, "param", file)):
        key = f"param[{i}]"
        ps = parse_section(ParamSection, t, file=file, key=key)
        p = _path(ps.path, base_raw, file, f"{key}.path")
        if p.address in seen:
            raise ConfigError(f"path '{ps.path}' is already set by {seen[p.address]}", file=file, key=f"{key}.path")
        seen[p.address] = key
        given = [k for k in ("values", "range", "dist") if getattr(ps, k) is not None]
        if len(given) != 1:
            raise ConfigError("give exactly one of values, range or dist", file=file, key=key)
        if ps.values is not None:
            if not ps.values:
                raise ConfigError("empty list: a varied parameter needs at least one value", file=file, key=f"{key}.values")
            dup = _first_duplicate(ps.values)
            if dup is not None:
                raise ConfigError(f"value {dup!r} is listed twice", file=file, key=f"{key}.values")
            grid_axes.append((p, list(ps.values), f"{key}.values"))
            params.append(VariedParam(p, "list", key))
        elif ps.range is not None:
            rng = parse_section(RangeSpec, ps.range, file=file, key=f"{key}.range")
            grid_axes.append((p, range_values(rng), f"{key}.range"))
            params.append(VariedParam(p, "grid", key))
        else:
            dist = parse_section(DistSpec, ps.dist, file=file, key=f"{key}.dist")
            dists.append((p, dist, f"{key}.dist"))
            params.append(VariedParam(p, "draw", key))
    draws_raw = data.get("draws")
    draws = parse_section(DrawsSpec, draws_raw, file=file, key="draws") if draws_raw is not None else None
    if dists and (draws is None or draws.seed is None):
        raise ConfigError(f"random draws need a seed ({dists[0][2]} is drawn): add seed = <integer> to [draws] so the "
                          "campaign is reproducible", file=file, key="draws.seed")
    if draws is not None and not dists:
        raise ConfigError("[draws] is given but no [[param]] has a dist", file=file, key="draws")

    listed: list[dict[ParamPath, Any]] = []
    case_paths: dict[tuple, ParamPath] = {}
    for i, t in enumerate(_tables(data, "case", file)):
        entry = {}
        for text, value in t.items():
            key = f'case[{i}]."{text}"'
            p = _path(text, base_raw, file, key)
            if p.address in seen and seen[p.address] != "case":
                raise ConfigError(f"path '{text}' is already set by {seen[p.address]}", file=file, key=key)
            if p.address not in case_paths:
                case_paths[p.address] = p
                params.append(VariedParam(p, "case", f"case[{i}]"))
            seen[p.address] = "case"
            entry[case_paths[p.address]] = value
        listed.append(entry)

    # metrics
    info = scenario_info(base_scen)
    metrics: list[MetricSpec] = []
    for i, t in enumerate(_tables(data, "metric", file)):
        key = f"metric[{i}]"
        common = parse_section(MetricCommon, {k: t[k] for k in ("name", "kind", "worst") if k in t}, file=file, key=key)
        if common.kind not in METRIC_KINDS:
            raise ConfigError(f"unknown metric kind '{common.kind}' (known: {', '.join(METRIC_KINDS)})", file=file, key=f"{key}.kind")
        if common.worst not in ("high", "low", "none"):
            raise ConfigError(f"worst must be 'high', 'low' or 'none', got {common.worst!r}", file=file, key=f"{key}.worst")
        if any(m.name == common.name for m in metrics):
            raise ConfigError(f"metric name '{common.name}' is used twice", file=file, key=f"{key}.name")
        kind = METRIC_KINDS[common.kind]
        cfg = parse_section(kind.config_cls, {k: v for k, v in t.items() if k not in ("name", "kind", "worst")}, file=file, key=key)
        try:
            kind.check(cfg, info)
            suffixes = tuple(kind.columns(cfg, info))
        except ValueError as exc:
            raise ConfigError(str(exc), file=file, key=key) from None
        metrics.append(MetricSpec(common.name, common.kind, common.worst, cfg, suffixes))
    if not metrics:
        raise ConfigError("a campaign needs at least one [[metric]]", file=file, key="metric")

    stop = parse_section(StopSection, _table(data, "stop", file), file=file, key="stop")
    summary = parse_section(SummarySection, _table(data, "summary", file), file=file, key="summary")
    columns = [c for m in metrics for c in m.columns]
    for j, r in enumerate(summary.rank_by):
        if _match_column(r, columns) is None:
            raise ConfigError(f"'{r}' is not a metric column (columns: {', '.join(columns)})", file=file, key=f"summary.rank_by[{j}]")

    # cases
    version = code_version()
    grid = list(itertools.product(*[vals for _, vals, _ in grid_axes])) or [()]
    drawn = draw_values(draws, [(p.text, d) for p, d, _ in dists]) if dists else [[]]
    listed = listed or [{}]
    n_total = len(listed) * len(grid) * len(drawn)
    n = n_total if limit is None else min(limit, n_total)
    cases: list[Case] = []
    checked: set[str] = set()
    file_cache: dict[Path, str] = {}  # the files the cases name are read once per load
    for index, (entry, g, d) in enumerate(itertools.product(listed, grid, drawn)):
        if index >= n:
            break
        pairs = list(entry.items()) + [(p, v) for (p, _, _), v in zip(grid_axes, g)] + [(p, v) for (p, _, _), v in zip(dists, d)]
        scen = with_values(base_raw, pairs)
        cid = case_address(scen, scen_path.parent, version, file_cache)
        if cid not in checked:
            try:
                parse_scenario(scen, scen_file)
            except ConfigError as exc:
                raise _culprit(exc, index, pairs, base_raw, scen_file, file, grid_axes, dists) from None
            checked.add(cid)
        values = {p.text: v for p, v in pairs}
        cases.append(Case(index, cid, {vp.path.text: values.get(vp.path.text) for vp in params}, scen))
    return Campaign(file, sec, scen_file, base_raw, params, cases, metrics, stop, summary, version)


def _first_duplicate(values: list[Any]) -> Any:
    seen = set()
    for v in values:
        k = _canonical(v)
        if k in seen:
            return v
        seen.add(k)
    return None


def _match_column(name: str, columns: list[str]) -> str | None:
    """A column by its full name or by its name without the trailing [unit]."""
    if name in columns:
        return name
    hits = [c for c in columns if c.rsplit("[", 1)[0] == name]
    return hits[0] if len(hits) == 1 else None


def _culprit(exc: ConfigError, index: int, pairs, base_raw: dict, scen_file: str, file: str, grid_axes, dists) -> ConfigError:
    """Name the campaign key whose value the scenario rejects (tried one value at a time)."""
    keys = {id(p): k for p, _, k in grid_axes} | {id(p): k for p, _, k in dists}
    for p, v in pairs:
        try:
            parse_scenario(with_values(base_raw, [(p, v)]), scen_file)
        except ConfigError as one:
            key = keys.get(id(p), f'case."{p.text}"')
            if "unknown parameter" in str(one) and key.startswith("param["):  # a free table (plant params) lacks the key
                return ConfigError(f"unknown parameter path '{p.text}': {one}", file=file, key=key.rsplit(".", 1)[0] + ".path")
            return ConfigError(f"case {index}: {p.text} = {v!r} is rejected by the scenario: {one}", file=file, key=key)
    desc = ", ".join(f"{p.text} = {v!r}" for p, v in pairs)
    return ConfigError(f"case {index} ({desc}) is rejected by the scenario: {exc}", file=file, key="param")


def match_column(name: str, columns: list[str]) -> str | None:
    return _match_column(name, columns)


def is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))

