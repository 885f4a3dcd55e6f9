"""(5.23) on the drag cue's jump (issue 20, the 2L-ILC's p_wid sawtooth).

On the simulated clutch the drag threshold is reached either in the dip (an early drag, ~18 ms
before the end of the dip) or, by a pulse a fraction of a ms shorter, ~40 ms into the rise: no
p_wid puts the drag at t_drag,ideal. With the one-sided late-drag limit, (5.23) then has no
fixed point: p_wid creeps up eta1 * limit per update and drops eta1 * 18 ms when the drag comes
in the dip. ``drag_bracket`` bisects the bracket and holds its late side. The synthetic cue
below has that jump; the last test runs the 2L-ILC on the simulated clutch, where the old law
did not converge on seed 0 within 150 trials (measured: p_wid 0.088-0.094 s sawtooth,
ṡ_init steps up to 5x the criterion's 2 %).
"""

import dataclasses
import math

import pytest

from rtctl.apps.clutch import convergence
from rtctl.apps.clutch.learn import ilc_clutch as ic
from rtctl.apps.clutch.learn.bench import Conditions
from rtctl.apps.clutch.learn.methods import _ranges_2l
from rtctl.apps.clutch.learning import EngagementRecord, TwoLevelConfig, TwoLevelLearner
from rtctl.apps.clutch.reference import t_contact_ideal, t_drag_ideal
from rtctl.errors import ConfigError, ModelError

EARLY_S, LATE_S = 0.018, 0.040  # the jump measured on the simulated clutch (2L-ILC, seed 0)


def _run(cfg: TwoLevelConfig, jump_at, n: int) -> list[float]:
    """p_wid per update against a drag cue that jumps at p_wid = jump_at(k) (contact at t_switch)."""
    L = TwoLevelLearner(cfg)
    p = {"p_wid[s]": 0.20, "p_low[bar]": 6.0, "s_init[1]": 1.0, "s_dot_init[1/s]": 0.0}
    out = []
    for k in range(n):
        pw = p["p_wid[s]"]
        out.append(pw)
        if pw >= jump_at(k):  # long pulse: threshold reached in the dip (overfilling: the further, the earlier)
            t_drag = t_drag_ideal(pw) - EARLY_S - (pw - jump_at(k))
        else:
            t_drag = t_drag_ideal(pw) + LATE_S
        p = L.update(EngagementRecord(k, p, t_drag_s=t_drag, t_contact_s=t_contact_ideal(pw))).params
    return out


def _cfg(bracket: bool) -> TwoLevelConfig:
    return dataclasses.replace(ic.scenario_two_level(), drag_bracket=bracket)


def test_one_sided_limit_makes_the_sawtooth():
    """The cause: without the bracket p_wid keeps dropping eta1 * EARLY_S below the jump."""
    cfg = _cfg(False)
    pw = _run(cfg, lambda k: 0.0935, 120)
    drops = [a - b for a, b in zip(pw[60:], pw[61:]) if b < a]
    assert drops and min(drops) > 0.8 * abs(cfg.eta1) * EARLY_S  # one early step each time: ~5.4 ms


def test_bracket_holds_p_wid_at_the_late_side_of_the_jump():
    cfg = _cfg(True)
    jump = 0.0935
    pw = _run(cfg, lambda k: jump, 60)
    step = abs(cfg.eta1) * cfg.drag_error_limit_s
    tail = pw[-20:]
    assert max(tail) == min(tail)  # settled: no change at all
    assert jump - step <= tail[-1] < jump  # the late side, within one limited step of the jump
    k = convergence.engagements_to_converge([{"p_wid[s]": v} for v in pw], {"p_wid[s]": cfg.p_wid_s[:2]})
    assert k is not None and k < 30


def test_bracket_reopens_when_the_jump_moves_down():
    """An early drag at the held p_wid (the jump has moved below it) reopens the bracket's low
    side: p_wid re-settles at the new jump's late side. (A jump that moves up is not followed
    within a run: a late drag does not say how far below the jump p_wid is; see TwoLevelConfig.)"""
    cfg = _cfg(True)
    step = abs(cfg.eta1) * cfg.drag_error_limit_s
    pw = _run(cfg, lambda k: 0.0935 if k < 40 else 0.0900, 120)
    assert pw[39] >= 0.0900  # held above the new jump before it moved
    assert 0.0900 - step <= pw[-1] < 0.0900
    assert pw[-1] == pw[-10]


def test_drag_bracket_must_be_bool():
    with pytest.raises(ModelError, match="drag_bracket"):
        TwoLevelConfig(drag_bracket=1)
    with pytest.raises(ConfigError) as e:
        ic.ILC2LConfig(drag_bracket="yes")
    assert e.value.key == "ilc.drag_bracket"


def test_2l_ilc_converges_on_the_clutch_where_the_sawtooth_did_not():
    """Seed 0, 150 trials (the comparison's nominal budget): the old law's p_wid sawtooth kept
    ṡ_init stepping above 2 % of its range to the end; with the bracket every parameter settles."""
    r = ic.run_2l_ilc(ic.ILC2LConfig(), Conditions(noise_seed=0), 150)
    rng = _ranges_2l()
    k = convergence.engagements_to_converge(r.params, rng)
    assert k is not None and k <= 120
    pw = [p["p_wid[s]"] for p in r.params[k:]]
    assert max(pw) - min(pw) < 0.02 * (rng["p_wid[s]"][1] - rng["p_wid[s]"][0])
    assert not any(t["unsafe"] for t in r.trials)
    assert all(math.isfinite(p["s_dot_init[1/s]"]) for p in r.params)
