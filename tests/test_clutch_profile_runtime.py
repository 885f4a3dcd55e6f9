"""GA and PGPE in the rate-group runtime (rtctl/scenarios/clutch_ga.toml, clutch_pgpe.toml),
against the trial bench (rtctl.apps.clutch.learn.bench) as the second computation:

* every runtime engagement, re-run on the bench from the same plant state (the run's recorded
  commands replayed into a fresh plant up to the engagement's pre-roll), gives the same score
  bit for bit; a bench trial from a fresh plant (what the offline comparison runs) differs only
  by the sensor-noise realisation (the noise stream and the encoder phase carry on across
  engagements in one run), within 1 % in jerk and 1 ms in engagement time;
* the learner's reward is (B.5) of the bench's score, and the runtime GA proposes what the
  bench's GA search proposes on the same scores;
* a short GA and a short PGPE run improve their reward; an unsafe engagement (a NaN sensor)
  is scored, recorded and discarded, and the run goes on; a bad method name exits 2 naming the key.
"""

import tomllib
from pathlib import Path

import numpy as np
import pytest

from plants.clutch import I_CMD, RESET, WetClutch
from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.learn.bench import Conditions, run_trial
from rtctl.apps.clutch.learn.current_profile import NAMES, CurrentProfile
from rtctl.apps.clutch.learn.evaluate import ProfileEvaluator, score_engagement
from rtctl.apps.clutch.learn.ga import GASearch
from rtctl.apps.clutch.learn.reward import RewardConfig
from rtctl.apps.clutch.profile_learners import GALearnerConfig
from rtctl.apps.clutch.profile_task import PH_PRE
from rtctl.rig.run import run_scenario
from rtctl.rig.scenario import parse_scenario, scenario_path
from rtctl.runtime.recorder import load_run
from tests.scenario_edits import run_edited_scenario



def _scenario(name: str, **edit):
    path = scenario_path(f"clutch_{name}.toml")
    data = tomllib.loads(Path(path).read_text())
    tasks = {t["name"]: t for t in data["task"]}
    for k, v in edit.get("scenario", {}).items():
        data["scenario"][k] = v
    data["task"][0].update(edit.get("profile", {}))  # the 1 ms task (profile / plan)
    tasks["learn"].setdefault(name, {}).update(edit.get("learner", {}))
    if "sensor_faults" in edit:
        data["plant"][0]["sensor_faults"] = edit["sensor_faults"]
    return parse_scenario(data, str(path)), data


def _run(tmp_path, name, **edit):
    scen, data = _scenario(name, **edit)
    r = run_scenario(scen, run_dir=tmp_path / name)
    run = load_run(r.result.run_dir)
    assert run.status == "completed"
    return run, data


def _engagements(run):
    """Per engagement: the release its pre-roll began, the profile it ran and its record."""
    _, ph = run.signal(cs.PROFILE_PHASE)
    starts = np.flatnonzero((ph[1:] == PH_PRE) & (ph[:-1] != PH_PRE)) + 1
    count = run.signal(cs.prec("count"))[1]
    out = []
    for e in range(int(count[-1])):
        k = int(np.flatnonzero(count >= e + 1)[0])
        rec = {f: float(run.signal(cs.prec(f))[1][k]) for f, _ in cs.PREC_FIELDS}
        theta = np.array([run.signal(cs.profile_param(n))[1][starts[e]] for n in NAMES])
        out.append((int(starts[e]), theta, rec))
    return out


def _learner_values(run, signal):
    """The supervisor's ``signal`` after each update, by engagement index (from for_engagement)."""
    _, n = run.signal("learn.for_engagement[1]")
    _, v = run.signal(signal)
    return {int(a) - 1: float(b) for a, b in zip(n, v) if a > 0}


def _plant_conditions(data):
    p = data["plant"][0]["params"]
    return Conditions(p["temperature_C"], p["J_out_kgm2"], p["noise_seed"])


def test_runtime_engagements_score_as_the_trial_bench_and_the_ga_proposes_as_the_bench_search(tmp_path):
    run, data = _run(tmp_path, "ga", scenario={"duration_s": 9.0}, profile={"n_engagements": 8})
    cond = _plant_conditions(data)
    _, i_cmd = run.signal(cs.I_CMD)
    _, reset = run.signal(cs.RESET)
    engs = _engagements(run)
    assert len(engs) == 8
    log_r = _learner_values(run, "learn.last_log_reward[1]")
    cfg = GALearnerConfig(**{k: v for k, v in data["task"][1]["ga"].items()})
    search = GASearch(cfg.search_config(), cfg.seed)
    reward = cfg.reward
    fresh_dev = []
    for e, (j0, theta, rec) in enumerate(engs):
        # the runtime ran what the bench's GA search asks for, told the bench's scores so far
        np.testing.assert_array_equal(theta, search.ask())
        plant = WetClutch(cond.params())
        for j in range(j0):  # the run's commands up to this engagement's pre-roll
            plant.step(1e-3, {I_CMD: float(i_cmd[j]), RESET: float(reset[j])})
        tr = run_trial(CurrentProfile.from_vector(theta).current_A, cond, plant=plant)
        assert rec["max_jerk"] == tr.max_abs_jerk and rec["eng_time"] == tr.engagement_time_s
        assert rec["t_contact"] == tr.t_contact_s and rec["samples"] == len(tr.t_s)
        assert rec["unsafe"] == float(tr.unsafe) and rec["diverged"] == float(tr.diverged)
        assert (rec["n_i_5_34"], rec["n_p_5_34"], rec["n_i_5_36"]) == tuple(
            float(tr.violations[k]) for k in ("i_5_34", "p_5_34", "i_5_36"))
        assert rec["p_above_14"] == tr.worst_excess["p_above_14_bar"]
        assert rec["i_outside_5_36"] == tr.worst_excess["i_outside_5_36_A"]
        sc = score_engagement(theta, tr.max_abs_jerk, tr.engagement_time_s, tr.unsafe, tr.worst_excess, reward)
        assert log_r[e] == sc.log_reward  # the learner's reward: (B.5) of the bench's score
        search.tell(sc)
        fresh = ProfileEvaluator(cond, reward, pretest=False)(theta)  # a fresh plant: other noise draws
        fresh_dev.append((abs(fresh.max_abs_jerk - rec["max_jerk"]) / rec["max_jerk"],
                          abs(fresh.engagement_time_s - rec["eng_time"])))
        assert fresh.unsafe == bool(rec["unsafe"])
    dev = np.array(fresh_dev)
    assert dev[:, 0].max() < 1e-2 and dev[:, 1].max() <= 1e-3 + 1e-12, dev
    assert search.generation == 1  # population 8: the first generation closed, the second started


def _by_generation(values, population):
    n = len(values) // population * population
    return np.array(values[:n]).reshape(-1, population)


def test_a_short_ga_run_in_the_runtime_improves_its_reward(tmp_path):
    run, data = _run(tmp_path, "ga")  # 8 x 4 generations, then the best chromosome twice
    ga = data["task"][1]["ga"]
    pop, gens = ga["population"], ga["generations"]
    log_r = _learner_values(run, "learn.last_log_reward[1]")
    n = pop * gens
    assert sorted(log_r) == list(range(n + 2))
    per_gen = _by_generation([log_r[e] for e in range(n)], pop)
    played = [log_r[n], log_r[n + 1]]
    first = per_gen[0]
    assert np.median(per_gen[-1]) > np.median(first) + 10.0  # the population moved to better profiles
    assert min(played) > first.max()  # the answer beats every chromosome of generation 0
    unsafe = [rec["unsafe"] for _, _, rec in _engagements(run)]
    assert sum(unsafe[:pop]) > 0 and sum(unsafe[n:]) == 0
    assert _learner_values(run, "learn.search_steps[1]")[n + 1] == gens
    # the run summary's review counts what the profile task counted
    from rtctl.apps.clutch.profile_review import REVIEW

    assert REVIEW.applies(run)
    v = REVIEW.verdict(run)
    assert v["engagements"] == run.task_counters["profile"]["engagements"] == n + 2
    assert v["unsafe"] == run.task_counters["profile"]["unsafe_engagements"] == sum(unsafe)


def test_a_short_pgpe_run_in_the_runtime_improves_its_reward(tmp_path):
    run, data = _run(tmp_path, "pgpe")  # 12 symmetric updates, then mu played
    cfg = data["task"][1]["pgpe"]
    n = 2 * cfg["updates"]
    log_r = _learner_values(run, "learn.last_log_reward[1]")
    engs = _engagements(run)
    assert len(engs) == data["task"][0]["n_engagements"] > n
    played = [log_r[e] for e in range(n, len(engs))]
    # mu at the start, scored on the trial bench (fresh plant, the run's seed)
    start = ProfileEvaluator(_plant_conditions(data), RewardConfig(), pretest=False)(np.array(cfg["init"]))
    assert not start.unsafe
    assert max(played) - min(played) < 0.05 * abs(np.mean(played))  # one profile, noise only
    assert np.mean(played) > start.log_reward + 10.0, (played, start.log_reward)
    assert np.all(np.array([rec["unsafe"] for _, _, rec in engs[n:]]) == 0)


def test_an_unsafe_engagement_is_scored_recorded_and_discarded_and_the_run_goes_on(tmp_path):
    # the output-speed sensor reads NaN during the second engagement (started ~1.39 s): diverged
    faults = [{"signal": "clutch.w_out[rpm]", "t_s": 1.6, "duration_s": 0.02}]
    run, _ = _run(tmp_path, "ga", scenario={"duration_s": 5.0}, profile={"n_engagements": 4}, sensor_faults=faults)
    engs = _engagements(run)
    assert len(engs) == 4
    hit = [e for e, (j0, _, rec) in enumerate(engs) if rec["diverged"] == 1.0]
    assert hit == [1] and engs[1][2]["unsafe"] == 1.0 and engs[1][2]["max_jerk"] == cs.NOT_OBSERVED
    assert run.task_counters["profile"]["diverged_engagements"] == 1
    assert run.task_counters["profile"]["exceptions"] == 0 and run.task_counters["learn"]["exceptions"] == 0
    # scored as unsafe: counted by the learner, the search got fitness 0 for it and moved on
    unsafe_count = _learner_values(run, "learn.unsafe_engagements[1]")
    assert unsafe_count[1] == unsafe_count[0] + 1
    assert engs[2][2]["samples"] > 0 and engs[2][2]["diverged"] == 0.0


@pytest.mark.parametrize("old,new,key,words", [
    ('learner = "ga"', 'learner = "gaa"', "task[1].learner", "unknown learner 'gaa' (known: two_level, ga, pgpe, io, 2l_ilc)"),
    ("population = 8", "population = 1", "task[1].ga.population", "population must be an integer >= 2"),
    ("seed = 0", "seed = 0\ninit = [0.5, 0.2, 0.2, 0.2, 0.2]", "task[1].ga.init", "d1[s] = 0.5 outside its range"),
])
def test_a_bad_method_or_key_is_refused_by_key_with_exit_2(tmp_path, old, new, key, words):
    r = run_edited_scenario(tmp_path, "clutch_ga.toml", old, new)
    assert r.returncode == 2, r.stderr
    assert f"key '{key}'" in r.stderr and words in r.stderr, r.stderr
    assert not (tmp_path / "run").exists()


# -- IO (B.2.2) in the runtime --------------------------------------------------------------------
def test_runtime_io_equals_the_bench_io_core_on_the_replayed_trials(tmp_path):
    from rtctl.apps.clutch.learn.bench import applied_current
    from rtctl.apps.clutch.learn.io_clutch import IOConfig, IOCore, io_trial_data

    run, data = _run(tmp_path, "io", scenario={"duration_s": 10.0}, profile={"n_engagements": 5})
    cond = _plant_conditions(data)
    io = data["task"][1]["io"]
    cfg = IOConfig(Ts_s=io["Ts_s"], horizon_s=io["horizon_s"])
    _, i_cmd = run.signal(cs.I_CMD)
    _, reset = run.signal(cs.RESET)
    _, phase = run.signal(cs.PROFILE_PHASE)
    starts = np.flatnonzero((phase[1:] == PH_PRE) & (phase[:-1] != PH_PRE)) + 1
    count = run.signal(cs.prec("count"))[1]
    diag = {n: _learner_values(run, f"learn.{n}") for n in ("p1[bar]", "v_trans[1/s]", "pred_err_p[bar]", "pred_err_s[1]")}
    core = IOCore(cfg)  # the bench's IO, told the bench's re-run of each engagement
    assert int(count[-1]) == 5
    for e in range(5):
        u, K1 = core.plan()
        j0 = int(starts[e])
        k = int(np.flatnonzero(count >= e + 1)[0])
        rec = {f: float(run.signal(cs.prec(f))[1][k]) for f, _ in cs.PREC_FIELDS}
        n = int(rec["samples"])
        n_pre = 50
        np.testing.assert_array_equal(i_cmd[j0 + n_pre: j0 + n_pre + n], applied_current(core.current_1ms(u, K1))[:n])
        plant = WetClutch(cond.params())
        for j in range(j0):
            plant.step(1e-3, {I_CMD: float(i_cmd[j]), RESET: float(reset[j])})
        tr = run_trial(core.current_1ms(u, K1), cond, plant=plant, slip_phase_start_s=K1 * cfg.Ts_s)
        assert (rec["max_jerk"], rec["eng_time"], rec["samples"], rec["n_i_5_36"]) == (
            tr.max_abs_jerk, tr.engagement_time_s, len(tr.t_s), float(tr.violations["i_5_36"]))
        e_f, e_s = core.learn(u, K1, io_trial_data(tr, K1, cfg))
        # the runtime learner learned the same from the record's 20 ms data as the bench from its trial
        assert (diag["pred_err_p[bar]"][e], diag["pred_err_s[1]"][e]) == (e_f, e_s)
        assert (diag["p1[bar]"][e], diag["v_trans[1/s]"][e]) == (core.p1, core.x_trans[1])


def test_io_in_the_runtime_learns_its_models_and_its_constraint_parameters_converge(tmp_path):
    from rtctl.apps.clutch import convergence
    from rtctl.apps.clutch.learn.io_clutch import IO_RANGES

    run, data = _run(tmp_path, "io")  # 12 engagements from the initial models
    n = data["task"][0]["n_engagements"]
    v = {k: _learner_values(run, f"learn.{k}") for k in ("pred_err_p[bar]", "pred_err_s[1]", "j_max_planned[1/s2]",
                                                         "p1[bar]", "s_trans[1]", "v_trans[1/s]", "t_fill[s]")}
    assert sorted(v["p1[bar]"]) == list(range(n))
    first_p, last_p = v["pred_err_p[bar]"][0], np.mean([v["pred_err_p[bar]"][e] for e in range(n - 4, n)])
    first_s, last_s = v["pred_err_s[1]"][0], np.mean([v["pred_err_s[1]"][e] for e in range(n - 4, n)])
    assert last_p < 0.6 * first_p and last_s < 0.6 * first_s  # fig. B.8: the models learn the plant
    assert all(v["j_max_planned[1/s2]"][e] > 0 for e in range(n))  # (B.4) feasible before every engagement
    history = [{k: v[k][e] for k in IO_RANGES} for e in range(n)]
    assert convergence.engagements_to_converge(history, IO_RANGES) is not None
    assert run.task_counters["plan"]["unsafe_engagements"] == 0
