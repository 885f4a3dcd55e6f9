"""Campaign files without running a cluster: paths, TOML writing, sampling, validation errors."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from rtctl.campaign.paths import format_path, parse_path, resolve_path, set_value, with_values
from rtctl.campaign.sampling import DistSpec, DrawsSpec, RangeSpec, draw_values, range_values
from rtctl.campaign.spec import embedded_campaigns, load_campaign
from rtctl.errors import ConfigError
from rtctl.rig.scenario import parse_scenario
from rtctl.tomlwrite import dumps

MSD = Path(__file__).resolve().parent.parent / "rtctl" / "scenarios" / "msd_epsac.toml"  # not the default: that may change
BASE = tomllib.loads(MSD.read_text())


# -- paths ---------------------------------------------------------------------------------
def test_path_syntax():
    assert parse_path('plant.msd.held_inputs."msd.n[mm]"') == ["plant", "msd", "held_inputs", "msd.n[mm]"]
    assert parse_path("task.setpoint.values[2]") == ["task", "setpoint", "values", 2]
    assert parse_path("plant.msd.sensor_faults[0].t_s") == ["plant", "msd", "sensor_faults", 0, "t_s"]
    for p in ("task.setpoint.values[2]", 'plant.msd.held_inputs."msd.n[mm]"', "scenario.duration_s"):
        assert format_path(parse_path(p)) == p
    for bad in ("", "plant..x", "plant.msd.", ".plant", "plant.msd.params.x y", 'plant.""'):
        with pytest.raises(ValueError):
            parse_path(bad)


def test_paths_resolve_to_scenario_keys():
    p = resolve_path("task.epsac.horizons.N2", BASE)
    assert p.address == ("task", 2, "horizons", "N2")
    assert resolve_path("task.setpoint.values[1]", BASE).address == ("task", 0, "values", 1)
    assert resolve_path("scenario.duration_s", BASE).address == ("scenario", "duration_s")
    assert resolve_path("task.epsac.lam", BASE).address == ("task", 2, "lam")  # a default, not in the file
    assert resolve_path("plant.msd.params.m_kg", BASE).address == ("plant", 0, "params", "m_kg")  # free table
    out = with_values(BASE, [(resolve_path("task.epsac.lam", BASE), 0.25), (resolve_path("task.setpoint.values[1]", BASE), -1.0)])
    assert out["task"][2]["lam"] == 0.25 and out["task"][0]["values"] == [1.5, -1.0, 0.5, 1.8]
    assert "lam" not in BASE["task"][2]  # the base is not touched
    parse_scenario(out, "x.toml")


@pytest.mark.parametrize(
    "path, words",
    [
        ("plant.msx.params.m_kg", ["no plant named 'msx'", "'msd'"]),
        ("task.epsac.lamda", ["has no key 'lamda'", "lam"]),
        ("task.epsac.horizons.N3", ["has no key 'N3'", "N2"]),
        ("task.setpoint.values[4]", ["4 element(s)", "no [4]"]),
        ("task.setpoint.values.x", ["is a list"]),
        ("scenario.clock", ["simulated clock"]),
        ("scenario.output_dir", ["output directory"]),
        ("task.epsac.name", ["name"]),
        ("task.epsac.lam.x", ["single value"]),
        ("controller.epsac.lam", ["must start with"]),
        ("plant.msd", ["plant.<plant name>.<key>"]),
    ],
)
def test_bad_paths_name_the_problem(path, words):
    with pytest.raises(ValueError) as e:
        resolve_path(path, BASE)
    for w in words:
        assert w in str(e.value)


def test_set_value_creates_missing_tables():
    raw = {"task": [{"name": "a"}]}
    from rtctl.campaign.paths import ParamPath

    set_value(raw, ParamPath("x", ("task", 0, "constraints", "u_max")), 2.0)
    assert raw == {"task": [{"name": "a", "constraints": {"u_max": 2.0}}]}


# -- TOML writer ---------------------------------------------------------------------------
def test_toml_writer_round_trips_the_embedded_scenarios():
    from importlib import resources
    from pathlib import Path

    files = sorted(Path(str(resources.files("rtctl") / "scenarios")).glob("*.toml"))
    assert files
    for f in files:
        data = tomllib.loads(f.read_text())
        assert tomllib.loads(dumps(data, header="a\nb")) == data


_scalars = st.one_of(
    st.booleans(), st.integers(-10**12, 10**12), st.floats(allow_nan=False), st.text(max_size=8),
)
_keys = st.text(min_size=1, max_size=6)
_values = st.recursive(_scalars, lambda inner: st.lists(inner, max_size=3) | st.dictionaries(_keys, inner, max_size=3), max_leaves=8)
_tables = st.recursive(
    st.dictionaries(_keys, _values, max_size=4),
    lambda inner: st.dictionaries(_keys, inner | st.lists(inner, min_size=1, max_size=2), max_size=3),
    max_leaves=6,
)


@settings(max_examples=150, deadline=None)
@given(_tables)
def test_toml_writer_round_trips_any_table(data):
    assert tomllib.loads(dumps(data)) == data


def test_toml_writer_keeps_floats_bit_for_bit():
    xs = [0.1, 1 / 3, 1e-300, 5e-324, 1.7976931348623157e308, -0.0, 123456789.123456789, math.inf, -math.inf]
    back = tomllib.loads(dumps({"x": xs}))["x"]
    assert [np.float64(a).tobytes() for a in back] == [np.float64(a).tobytes() for a in xs]
    assert math.isnan(tomllib.loads(dumps({"x": math.nan}))["x"])


# -- sampling ------------------------------------------------------------------------------
def test_ranges():
    assert range_values(RangeSpec(30.0, 80.0, num=6)) == [30.0, 40.0, 50.0, 60.0, 70.0, 80.0]
    assert range_values(RangeSpec(0.9, 1.1, step=0.1)) == pytest.approx([0.9, 1.0, 1.1])
    assert range_values(RangeSpec(5.0, 5.0, num=1)) == [5.0]
    assert range_values(RangeSpec(3.0, 1.0, step=-1.0)) == [3.0, 2.0, 1.0]
    for bad in (dict(num=0), dict(step=0.0), dict(step=-0.1), dict()):
        with pytest.raises(ValueError):
            RangeSpec(1.0, 2.0, **bad)


def test_draws_are_reproducible_and_per_parameter():
    d = DrawsSpec(n=50, seed=3)
    a = [("p.a", DistSpec("uniform", low=0.0, high=1.0)), ("p.b", DistSpec("normal", mean=1.0, std=0.1))]
    x1 = draw_values(d, a)
    assert x1 == draw_values(d, a)
    assert x1 != draw_values(DrawsSpec(n=50, seed=4), a)
    # adding a parameter leaves the draws of the others unchanged (one stream per path)
    x2 = draw_values(d, a + [("p.c", DistSpec("integers", low=1, high=3))])
    assert [r[:2] for r in x2] == x1
    assert {r[2] for r in x2} == {1, 2, 3}


def test_distributions_match_scipy():
    """Kolmogorov-Smirnov against scipy.stats' own distributions (seeded: deterministic)."""
    n = 4000
    cases = [
        (DistSpec("uniform", low=30.0, high=80.0), stats.uniform(30.0, 50.0)),
        (DistSpec("normal", mean=1.0, std=0.05), stats.norm(1.0, 0.05)),
        (DistSpec("loguniform", low=1e-3, high=1.0), stats.loguniform(1e-3, 1.0)),
        (DistSpec("normal", mean=9.0, std=1.5, low=5.0, high=10.0), stats.truncnorm((5 - 9) / 1.5, (10 - 9) / 1.5, 9.0, 1.5)),
    ]
    for dist, ref in cases:
        x = np.array(draw_values(DrawsSpec(n=n, seed=11), [("p", dist)]))[:, 0].astype(float)
        assert stats.kstest(x, ref.cdf).pvalue > 1e-3, dist
        if dist.low is not None:
            assert x.min() >= dist.low and x.max() <= dist.high


def test_latin_hypercube_puts_one_draw_in_every_stratum():
    n = 40
    rows = draw_values(DrawsSpec(n=n, seed=5, method="lhs"),
                       [("a", DistSpec("uniform", low=0.0, high=1.0)), ("b", DistSpec("uniform", low=5.0, high=30.0))])
    x = np.array(rows)
    for j, (lo, hi) in enumerate(((0.0, 1.0), (5.0, 30.0))):
        strata = np.floor((x[:, j] - lo) / (hi - lo) * n).astype(int)
        assert sorted(strata) == list(range(n))


def test_bad_distributions():
    for kw in (dict(kind="uniform", low=1.0, high=1.0), dict(kind="uniform", low=1.0), dict(kind="gauss", low=0.0, high=1.0),
               dict(kind="normal", mean=0.0, std=0.0), dict(kind="uniform", low=0.0, high=1.0, mean=3.0),
               dict(kind="loguniform", low=0.0, high=1.0), dict(kind="choice")):
        with pytest.raises(ValueError):
            DistSpec(**kw)
    with pytest.raises(ValueError, match="seed"):
        draw_values(DrawsSpec(n=3), [("p", DistSpec("uniform", low=0.0, high=1.0))])


# -- campaign files ------------------------------------------------------------------------
HEAD = """
[campaign]
name = "t"
scenario = "msd-epsac"

[fixed]
"scenario.duration_s" = 2.0

[[metric]]
name = "y"
kind = "signal"
signal = "msd.y[mm]"
stats = ["max_abs"]
"""


def _load(tmp_path, text, **kw):
    f = tmp_path / "c.toml"
    f.write_text(text)
    return load_campaign(f, **kw)


def test_case_product_and_limit(tmp_path):
    text = HEAD + """
[[param]]
path = "task.epsac.lam"
values = [0.0, 0.1]

[[param]]
path = "task.setpoint.values[1]"
range = { start = -1.5, stop = -0.5, num = 3 }

[[param]]
path = "plant.msd.params.y0_mm"
dist = { kind = "uniform", low = -0.1, high = 0.1 }

[draws]
n = 2
seed = 1

[[case]]
"task.epsac.horizons.N2" = 8

[[case]]
"task.epsac.horizons.N2" = 12
"""
    c = _load(tmp_path, text)
    assert len(c.cases) == 2 * 2 * 3 * 2
    assert c.param_columns == ["task.epsac.lam", "task.setpoint.values[1]", "plant.msd.params.y0_mm", "task.epsac.horizons.N2"]
    first = c.cases[0]
    assert first.scenario["task"][2]["horizons"]["N2"] == 8 and first.scenario["scenario"]["clock"] == "sim"
    assert first.scenario["scenario"]["duration_s"] == 2.0
    assert c.cases[-1].values["task.epsac.horizons.N2"] == 12
    assert len({k.case_id for k in c.cases}) == len(c.cases)
    # same file, same ids; limit keeps the first N
    assert [k.case_id for k in _load(tmp_path, text, limit=5).cases] == [k.case_id for k in c.cases[:5]]


def test_every_embedded_campaign_loads():
    names = embedded_campaigns()
    assert "msd-robustness" in names
    for name in names:
        c = load_campaign(name)
        assert c.cases and c.metrics


@pytest.mark.parametrize(
    "extra, key, words",
    [
        ('[[param]]\npath = "plant.msd.params.q"\nvalues = [1.0]\n', "param[0].path", ["unknown parameter path", "params.q"]),
        ('[[param]]\npath = "task.epsac.lamda"\nvalues = [1.0]\n', "param[0].path", ["unknown parameter path", "lamda"]),
        ('[[param]]\npath = "task.epsac.lam"\nrange = { start = 0.0, stop = 1.0, num = 0 }\n', "param[0].range", ["empty range"]),
        ('[[param]]\npath = "task.epsac.lam"\nrange = { start = 1.0, stop = 0.0, step = 0.1 }\n', "param[0].range", ["empty range"]),
        ('[[param]]\npath = "task.epsac.lam"\nvalues = []\n', "param[0].values", ["empty list"]),
        ('[[param]]\npath = "task.epsac.lam"\ndist = { kind = "uniform", low = 1.0, high = 0.5 }\n', "param[0].dist", ["empty range"]),
        ('[[param]]\npath = "task.epsac.lam"\ndist = { kind = "uniform", low = 0.0, high = 0.5 }\n', "draws.seed", ["seed"]),
        ('[[param]]\npath = "task.epsac.lam"\ndist = { kind = "uniform", low = 0.0, high = 0.5 }\n[draws]\nn = 4\n', "draws.seed", ["seed"]),
        ('[[param]]\npath = "task.epsac.horizons.N2"\nvalues = [8, 0]\n', "param[0].values", ["N2 = 0", "rejected"]),
        ('[[param]]\npath = "task.epsac.lam"\nvalues = [0.1, 0.1]\n', "param[0].values", ["twice"]),
        ('[[param]]\npath = "scenario.duration_s"\nvalues = [1.0]\n', "param[0].path", ["already set by fixed"]),
        ('[[param]]\npath = "task.epsac.lam"\n', "param[0]", ["exactly one of values, range or dist"]),
        ('[[metric]]\nname = "z"\nkind = "signal"\nsignal = "msd.z[mm]"\n', "metric[1]", ["no signal 'msd.z[mm]'"]),
        ('[[metric]]\nname = "z"\nkind = "histogram"\n', "metric[1].kind", ["unknown metric kind"]),
        ('[[metric]]\nname = "z"\nkind = "signal"\nsignal = "msd.y[mm]"\nstats = ["median"]\n', "metric[1]", ["unknown stat"]),
        ('[[metric]]\nname = "y"\nkind = "signal"\nsignal = "msd.y[mm]"\n', "metric[1].name", ["twice"]),
        ('[[metric]]\nname = "t"\nkind = "timing"\ntask = "epsacc"\n', "metric[1]", ["no task 'epsacc'"]),
        ('[stop]\nrule = "budget"\n', "stop", ["max_cases, max_wall_s"]),
        ('[stop]\nmax_cases = 3\n', "stop", ["budget"]),
        ('[summary]\nrank_by = ["y.rms"]\n', "summary.rank_by[0]", ["not a metric column"]),
        ('[extras]\nx = 1\n', "extras", ["unknown top-level key"]),
    ],
)
def test_bad_campaign_files_name_the_key(tmp_path, extra, key, words):
    with pytest.raises(ConfigError) as e:
        _load(tmp_path, HEAD + extra)
    assert e.value.key == key, str(e.value)
    assert e.value.file.endswith("c.toml")
    for w in words:
        assert w in str(e.value), str(e.value)


def test_bad_base_scenario_and_fixed(tmp_path):
    with pytest.raises(ConfigError) as e:
        _load(tmp_path, HEAD.replace('scenario = "msd-epsac"', 'scenario = "nope"'))
    assert e.value.key == "campaign.scenario" and "msd-epsac" in str(e.value)
    with pytest.raises(ConfigError) as e:
        _load(tmp_path, HEAD.replace('"scenario.duration_s" = 2.0', '"scenario.duration_s" = -2.0'))
    assert e.value.key == 'fixed."scenario.duration_s"' and "duration_s" in str(e.value)


# -- results table -------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_results_table_round_trips_exact_values(tmp_path, fmt):
    from rtctl.campaign.store import CampaignStore, read_table

    rows = [
        {"case": 0, "case_id": "a", "p": 0.1 + 0.2, "m[mm]": math.inf, "status": "ok", "error": ""},
        {"case": 1, "case_id": "b", "p": 1 / 3, "m[mm]": None, "status": "failed", "error": 'x, "quoted"\nline'},
    ]
    cols = ["case", "case_id", "p", "m[mm]", "status", "error"]
    path = CampaignStore(tmp_path).write_table(rows, cols, fmt)
    back = read_table(path)
    assert [r["p"] for r in back] == [0.1 + 0.2, 1 / 3]
    assert back[0]["m[mm]"] == math.inf and back[1]["m[mm]"] is None
    assert back[1]["error"] == 'x, "quoted"\nline' and back[0]["case"] == 0
