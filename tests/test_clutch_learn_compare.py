"""The clutch-learning comparison: bad input exits 2 naming the key; reduction to the keys
and orderings on synthetic records; the shared criterion on a parameter near zero."""

import math

import pytest

from rtctl.apps.clutch import convergence
from rtctl.apps.clutch.learn.compare import KEYS, orderings, reduce_keys
from rtctl.cli import main


@pytest.mark.parametrize("text,key,extra", [
    ("[ga]\npopulation = 1\n", "ga.population", ""),
    ("[pgpe]\nalpha_mu = -0.5\n", "pgpe.alpha_mu", ""),
    ("[io]\neta_p1 = -0.5\n", "io.eta_p1", ""),
    ("[ilc]\nalpha_fill = 2.5\n", "ilc.alpha_fill", "spectral radius"),
    ("[reward]\ngamma = -0.8\n", "reward.gamma", "nan"),
])
def test_bad_input_exits_2_naming_the_key(tmp_path, capsys, text, key, extra):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    rc = main(["reproduce", "clutch-learning", "--json", "--seeds", "1", "--config", str(cfg),
               "--output-dir", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2
    assert f"key '{key}'" in err and extra in err
    assert not (tmp_path / "out" / "clutch-learning" / "details.json").exists()


def _rec(trials, jerk, time_s, unsafe=0, hot=None, heavy=None):
    c = lambda k: {"trials_to_converge": k, "max_abs_jerk": jerk, "engagement_time_s": time_s, "unsafe_trials": unsafe}  # noqa: E731
    return {"nominal": c(trials), "hot": c(hot), "heavy": c(heavy)}


def test_reduce_and_orderings_on_synthetic_records():
    res = []
    for seed, (a, b) in enumerate(((10, 12), (14, 12))):
        res += [{"ok": True, "method": "2l_nmpc", "seed": seed, "record": _rec(a, 4.0, 1.2, hot=3, heavy=5)},
                {"ok": True, "method": "2l_ilc", "seed": seed, "record": _rec(30, 3.0, 1.4)},
                {"ok": True, "method": "io", "seed": seed, "record": _rec(b, 3.5, 1.3)},
                {"ok": True, "method": "ga", "seed": seed, "record": _rec(650, 4.5, 1.5, unsafe=7)},
                {"ok": True, "method": "pgpe", "seed": seed, "record": _rec(None if seed else 85, 3.9, 1.3)}]
    keys = reduce_keys(res)
    assert set(keys["2l_nmpc"]) == set(KEYS) | {"final_unsafe_of_last_5"}
    assert keys["2l_nmpc"]["trials_to_converge"] == {"median": 12.0, "range": [10.0, 14.0], "n": 2, "seeds": 2}
    assert keys["ga"]["unsafe_trials"]["median"] == 21.0  # nominal + hot + heavy
    o = orderings(keys)
    assert o["model_based_converge_in_fewer_trials"]["holds"] is True
    assert o["nmpc_and_io_converge_faster_than_ilc"]["holds"] is True
    # PGPE did not converge on seed 1: counts as not converged (inf), so not faster than GA
    assert o["pgpe_converges_in_fewer_trials_than_ga"]["holds"] is False
    assert o["model_based_lower_jerk_and_shorter_engagement"]["holds"] is True


def test_shared_criterion_is_relative_to_the_range_not_the_value():
    rng = {"s_dot_init[1/s]": (-5.0, 0.5)}
    h = [{"s_dot_init[1/s]": v} for v in (-2.0, -0.5, 0.01, -0.01, 0.02, 0.0, 0.01, -0.02, 0.0)]
    # changes of 0.01-0.03 around zero: huge relative to the value, < 2 % of the 5.5 1/s range
    assert convergence.engagements_to_converge(h, rng) == 2
    assert convergence.engagements_to_converge(h[:6], rng) is None  # too short to show 5 settled changes
