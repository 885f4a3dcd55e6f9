"""The appendix-B baselines after the convergence fixes (issue 20, acceptance 1): the trial
cues are the sequencer's (torque cues against the plant's true contact), the fill ILC
contracts on its window and never commands more than the static current of 14 bar, IO's
(B.4) stays feasible and its trials safe, the GA's mutation step shrinks per generation and
the new settings refuse bad values by key."""

import numpy as np
import pytest

from rtctl.apps.clutch.learn import ilc_clutch as ic
from rtctl.apps.clutch.learn.bench import TS_S, Conditions, run_trial
from rtctl.apps.clutch.learn.cues import trial_record
from rtctl.apps.clutch.learn.ga import GAConfig, run_ga
from rtctl.apps.clutch.learn.io_clutch import IOConfig, run_io
from rtctl.apps.clutch.learning import TwoLevelConfig
from rtctl.errors import ConfigError


def test_torque_cues_of_a_trial_date_the_true_contact():
    pw, pl = 0.09, 6.0
    r_f = ic._fill_ref(pw, pl)
    u = np.r_[ic._inverse(r_f), np.full(1500, ic._inverse(pl))]
    tr = run_trial(np.clip(u, 0.0, ic.FILL_I_MAX_A), Conditions(), slip_phase_start_s=r_f.size * TS_S)
    rec = trial_record(0, {}, tr, r_f.size * TS_S)
    assert np.isfinite(tr.t_contact_s) and np.isfinite(rec.t_contact_s)
    assert abs(rec.t_contact_s - tr.t_contact_s) <= 0.005  # dated back to the onset (cues validated at ±5 ms)
    assert rec.t_drag_s <= rec.t_contact_s
    legacy = trial_record(0, {}, tr, r_f.size * TS_S, cues="legacy")
    assert legacy.t_contact_s >= rec.t_contact_s  # the 4 rpm dip fires later than the dated onset


def test_ilc_high_level_is_the_scenario_s():
    tl = ic.ILC2LConfig().two_level
    assert tl != TwoLevelConfig() and tl.eta1 < 0 and tl.eta2 < 0


def test_fill_ilc_contracts_on_its_window_inside_14_bar():
    cfg = ic.ILC2LConfig(high_level_every=1000)  # references fixed: the low level alone
    r = ic.run_2l_ilc(cfg, Conditions(), 6, start={"params": {"p_wid[s]": 0.1, "p_low[bar]": 5.0, "s_init[1]": 1.0,
                                                              "s_dot_init[1/s]": 0.0}, "du_fill": [], "du_slip": []})
    fill = [e[0] for e in r.tracking_rms]
    assert fill[-1] < 0.8 * fill[0]  # measured 2.02 -> 1.42 bar (not monotonic: contact falls inside the window)
    assert all(t["violations"]["p_5_34"] == 0 for t in r.trials)
    assert float(np.max(r.last_trial.i_A[: int(round(0.2 / TS_S))])) <= ic.FILL_I_MAX_A + 1e-12


def test_io_solves_b4_every_engagement_and_stays_safe():
    r = run_io(IOConfig(), Conditions(), 6)
    assert all(j is not None for j in r.j_max_planned)
    assert not any(t["unsafe"] for t in r.trials)
    assert all(p["p1[bar]"] >= 3.0 for p in r.params)


def test_ga_mutation_step_shrinks_per_generation():
    seen = []

    class _S:
        def __init__(self, f):
            self.fitness = f

    def ev(theta):
        seen.append(np.asarray(theta).copy())
        return _S(-float(np.sum((np.asarray(theta) - 0.15) ** 2)))

    cfg = GAConfig(population=20, generations=12, crossover_rate=0.0, mutation_rate=1.0, elite=1)
    run_ga(ev, cfg, 0)
    pops = np.array(seen).reshape(12, 20, -1)
    spread = [float(np.mean(np.std(p, axis=0))) for p in pops]
    assert spread[-1] < 0.3 * spread[0]


@pytest.mark.parametrize("kw,key", [({"mutation_decay": 1.5}, "ga.mutation_decay"),
                                    ({"mutation_sigma_min": 0.5}, "ga.mutation_sigma_min")])
def test_new_ga_settings_refused_by_key(kw, key):
    with pytest.raises(ConfigError) as e:
        GAConfig(**kw)
    assert e.value.key == key


def test_ilc_slope_anchor_refused_by_key():
    with pytest.raises(ConfigError) as e:
        ic.ILC2LConfig(slope_anchor="middle")
    assert e.value.key == "ilc.slope_anchor"


def test_ilc_block_cues_refused_by_key():
    with pytest.raises(ConfigError) as e:
        ic.ILC2LConfig(block_cues=0)
    assert e.value.key == "ilc.block_cues"
