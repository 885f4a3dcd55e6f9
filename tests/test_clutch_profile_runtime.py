"""GA and PGPE in the rate-group runtime (rtctl/scenarios/clutch_ga.toml, clutch_pgpe.toml),
against the trial bench (rtctl.apps.clutch.learn.bench) as the second computation:

* every runtime engagement, re-run on the bench from the same plant state (the run's recorded
  commands replayed into a fresh plant up to the engagement's pre-roll), gives the same score
  bit for bit; a bench trial from a fresh plant (what the offline comparison runs) differs only
  by the sensor-noise realisation (the noise stream and the encoder phase carry on across
  engagements in one run), within 1 % in jerk and 1 ms in engagement time;
* the learner's reward is (B.5) of the bench's score, and the runtime GA proposes what the
  bench's GA search proposes on the same scores;
* with the reduced-load safety pre-test on (thesis B.4.2; the GA scenario's default), the
  runtime's candidates, pre-test verdicts and scores equal the bench's
  ``ProfileEvaluator(pretest=True)`` driving the same search, each engagement replayed at its
  load (the run's recorded commands and load selections) into a fresh plant; a candidate unsafe
  at the reduced load is never played at the full load;
* a short GA and a short PGPE run improve their reward; an unsafe engagement (a NaN sensor)
  is scored, recorded and discarded, and the run goes on; a bad method name or key exits 2 naming the key.
"""

import copy

import tomllib
from pathlib import Path

import numpy as np
import pytest

from plants.clutch import I_CMD, LOAD_SCALE, RESET, WetClutch
from rtctl.apps.clutch import signals as cs
from rtctl.apps.clutch.learn.bench import Conditions, run_trial
from rtctl.apps.clutch.learn.current_profile import NAMES, CurrentProfile
from rtctl.apps.clutch.learn.evaluate import ProfileEvaluator, score_engagement
from rtctl.apps.clutch.learn.ga import GASearch
from rtctl.apps.clutch.learn.reward import RewardConfig
from rtctl.apps.clutch.profile_learners import GALearner, GALearnerConfig, PGPELearner, PGPELearnerConfig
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
    run, data = _run(tmp_path, "ga", scenario={"duration_s": 9.0}, profile={"n_engagements": 8},
                     learner={"pretest": False})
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


def _loads(run, engs):
    """Per engagement: the load selection the profile task commanded at its bench reset (the
    recorded clutch.load_scale[1] in the release that started its pre-roll) and its record's."""
    _, cmd = run.signal(cs.LOAD_SCALE)
    _, rec = run.signal(cs.PREC_LOAD_SCALE)
    count = run.signal(cs.prec("count"))[1]
    out = []
    for e, (j0, _, _) in enumerate(engs):
        k = int(np.flatnonzero(count >= e + 1)[0])
        out.append((float(cmd[j0]), float(rec[k])))
    return out


def _candidate_scores(run, engs):
    """The learner's ln reward of each candidate, in order, at the engagement that closed it: an
    unsafe pre-test (reduced load) or a full-load engagement (a trial, or the answer played)."""
    log_r = _learner_values(run, "learn.last_log_reward[1]")
    loads = [rec for _, rec in _loads(run, engs)]
    return [log_r[e] for e, (_, _, rec) in enumerate(engs) if loads[e] >= 1.0 or rec["unsafe"]]


def _by_generation(values, population):
    n = len(values) // population * population
    return np.array(values[:n]).reshape(-1, population)


def test_a_short_ga_run_in_the_runtime_improves_its_reward(tmp_path):
    run, data = _run(tmp_path, "ga")  # 8 x 4 generations, each candidate pre-tested, then the best twice
    ga = data["task"][1]["ga"]
    assert ga["pretest"] is True
    pop, gens = ga["population"], ga["generations"]
    n = pop * gens
    engs = _engagements(run)
    assert len(engs) == data["task"][0]["n_engagements"]
    scores = _candidate_scores(run, engs)
    assert len(scores) == n + 2  # every candidate scored once, then the answer twice
    per_gen = _by_generation(scores[:n], pop)
    played, first = scores[n:], per_gen[0]
    assert np.median(per_gen[-1]) > np.median(first) + 10.0  # the population moved to better profiles
    assert min(played) > first.max()  # the answer beats every chromosome of generation 0
    loads = [rec for _, rec in _loads(run, engs)]
    unsafe = [rec["unsafe"] for _, _, rec in engs]
    pre = [e for e in range(len(engs)) if loads[e] < 1.0]
    pre_unsafe = [e for e in pre if unsafe[e]]
    full = [e for e in range(len(engs)) if loads[e] >= 1.0]
    # one pre-test per candidate; a full-load trial for each safe one; the answer (already safe) without one
    assert len(pre) == n and len(full) == n - len(pre_unsafe) + 2
    assert sum(unsafe[e] for e in full[-2:]) == 0
    last = {k: _learner_values(run, f"learn.{k}")[len(engs) - 1]
            for k in ("pretests[1]", "pretest_unsafe[1]", "trials[1]", "unsafe_trials[1]", "unsafe_engagements[1]",
                      "search_steps[1]")}
    assert (last["pretests[1]"], last["pretest_unsafe[1]"]) == (len(pre), len(pre_unsafe))
    assert last["trials[1]"] == n - len(pre_unsafe) and last["unsafe_trials[1]"] == sum(unsafe[e] for e in full[:-2])
    assert last["unsafe_engagements[1]"] == sum(unsafe) and last["search_steps[1]"] == gens
    assert 0 < len(pre_unsafe) < n  # the pre-test caught some candidates and passed others
    # the run summary's review counts what the profile task counted
    from rtctl.apps.clutch.profile_review import REVIEW

    assert REVIEW.applies(run)
    v = REVIEW.verdict(run)
    c = run.task_counters["profile"]
    assert v["engagements"] == c["engagements"] == len(engs)
    assert v["unsafe"] == c["unsafe_engagements"] == sum(unsafe)
    assert v["pretests"] == c["reduced_load_engagements"] == len(pre)
    assert v["pretest_unsafe"] == c["unsafe_reduced_load_engagements"] == len(pre_unsafe)
    assert v["full_load_unsafe"] == sum(unsafe[e] for e in full)


class _OutOfRun(Exception):
    pass


def _bench_replaying(run, data, engs, factor):
    """A ``trial`` for the bench's ProfileEvaluator that runs the run's next engagement on a fresh
    plant into which the run's recorded commands and load selections were replayed up to that
    engagement's pre-roll, at the load the evaluator asks for (its full conditions or
    ``cond.reduced_load(factor)``). Returns (trial, the list of (conditions, TrialResult) it ran)."""
    from rtctl.apps.clutch.learn.bench import run_trial as bench_trial

    cond = _plant_conditions(data)
    _, i_cmd = run.signal(cs.I_CMD)
    _, reset = run.signal(cs.RESET)
    _, load = run.signal(cs.LOAD_SCALE)
    replay = WetClutch(cond.params())
    state = {"j": 0, "e": 0}
    ran = []

    def trial(current_A, c):
        e = state["e"]
        if e >= len(engs):
            raise _OutOfRun
        j0 = engs[e][0]
        for j in range(state["j"], j0):
            replay.step(1e-3, {I_CMD: float(i_cmd[j]), RESET: float(reset[j]), LOAD_SCALE: float(load[j])})
        state["j"], state["e"] = j0, e + 1
        assert c in (cond, cond.reduced_load(factor))
        f = 1.0 if c == cond else factor
        tr = bench_trial(current_A, cond, plant=copy.deepcopy(replay), load_scale=f)
        ran.append((c, tr))
        return tr

    return trial, ran


@pytest.mark.parametrize("method,edit", [
    ("ga", {"scenario": {"duration_s": 17.0}, "profile": {"n_engagements": 20}}),
    ("pgpe", {"scenario": {"duration_s": 14.0}, "profile": {"n_engagements": 14},
              "learner": {"pretest": True, "init": [0.15, 0.15, 0.30, 0.20, 0.20]}}),
])
def test_with_the_pretest_the_runtime_equals_the_bench_evaluator_on_replayed_plants(tmp_path, method, edit):
    run, data = _run(tmp_path, method, **edit)
    engs = _engagements(run)
    assert len(engs) == data["task"][0]["n_engagements"]
    raw = data["task"][1][method]
    learner = (GALearner(GALearnerConfig(**raw)) if method == "ga" else
               PGPELearner(PGPELearnerConfig(**{**raw, "init": tuple(raw["init"])})))
    cfg = learner.config
    assert cfg.pretest and cfg.pretest_load_factor == 0.5
    search = learner.search  # the bench's search object, built as the runtime learner builds its own
    trial, ran = _bench_replaying(run, data, engs, cfg.pretest_load_factor)
    cond = _plant_conditions(data)
    ev = ProfileEvaluator(cond, cfg.reward, pretest=True, pretest_load_factor=cfg.pretest_load_factor, trial=trial)
    log_r = _learner_values(run, "learn.last_log_reward[1]")
    diag = {k: _learner_values(run, f"learn.{k}") for k in ("pretests[1]", "pretest_unsafe[1]", "trials[1]")}
    issued_load = _learner_values(run, f"learn.{cs.LEARNER_LOAD}")  # after engagement e: the load of e + 1
    loads = _loads(run, engs)
    verdicts = []
    while True:
        theta = search.ask()
        e0 = len(ran)
        try:
            sc = ev(theta)
        except _OutOfRun:
            break
        # the runtime ran the candidate the bench's search asks for: first at the reduced load, ...
        np.testing.assert_array_equal(engs[e0][1], theta)
        assert ran[e0][0] == cond.reduced_load(0.5) and loads[e0] == (0.5, 0.5)
        assert (issued_load[e0 - 1] if e0 else None) in (0.5, None)
        assert engs[e0][2]["unsafe"] == float(ran[e0][1].unsafe) == float(sc.pretest_unsafe)  # the pre-test's verdict
        verdicts.append(sc.pretest_unsafe)
        for e, (c, tr) in enumerate(ran[e0:], e0):  # each engagement scored as the bench's replayed trial
            rec = engs[e][2]
            seen = [x if np.isfinite(x) else cs.NOT_OBSERVED for x in (tr.max_abs_jerk, tr.engagement_time_s)]
            assert (rec["max_jerk"], rec["eng_time"], rec["samples"], rec["unsafe"]) == (*seen, len(tr.t_s),
                                                                                        float(tr.unsafe))
        if sc.pretest_unsafe:  # ... discarded, never at the full load
            assert len(ran) == e0 + 1 and not sc.ran_full_load
        else:  # ... then, safe, the same candidate at the full load: the trial
            assert len(ran) == e0 + 2 and ran[e0 + 1][0] == cond and loads[e0 + 1] == (1.0, 1.0)
            np.testing.assert_array_equal(engs[e0 + 1][1], theta)
        e_close = len(ran) - 1
        assert log_r[e_close] == sc.log_reward  # the learner's score of the candidate is the bench's
        assert (diag["pretests[1]"][e_close], diag["pretest_unsafe[1]"][e_close], diag["trials[1]"][e_close]) == (
            ev.pretests, sum(verdicts), ev.trials)
        search.tell(sc)
    assert len(verdicts) >= 6 and any(verdicts) and not all(verdicts)  # both verdicts occurred


def test_a_candidate_unsafe_at_the_reduced_load_is_never_run_at_the_full_load(tmp_path):
    """The output-speed sensor reads NaN during the pre-test of the GA's second candidate (the
    engagement from ~1.08 s; safe without the fault, tests above): that pre-test diverged, so
    the candidate is discarded and the next engagement is the third candidate's pre-test."""
    edit = {"scenario": {"duration_s": 6.0}, "profile": {"n_engagements": 5}}
    ref, _ = _run(tmp_path / "ref", "ga", **edit)
    faults = [{"signal": "clutch.w_out[rpm]", "t_s": 1.3, "duration_s": 0.02}]
    run, _ = _run(tmp_path / "fault", "ga", sensor_faults=faults, **edit)
    e_ref, e_run = _engagements(ref), _engagements(run)
    l_ref, l_run = _loads(ref, e_ref), _loads(run, e_run)
    # without the fault: candidate 1 pre-tested (engagement 1), safe, then played at the full load (2)
    np.testing.assert_array_equal(e_ref[1][1], e_ref[2][1])
    assert l_ref[1] == (0.5, 0.5) and e_ref[1][2]["unsafe"] == 0.0 and l_ref[2] == (1.0, 1.0)
    # with it: the same candidate's pre-test diverged; it never runs at the full load
    np.testing.assert_array_equal(e_run[1][1], e_ref[1][1])
    assert l_run[1] == (0.5, 0.5) and e_run[1][2]["diverged"] == 1.0 and e_run[1][2]["unsafe"] == 1.0
    assert l_run[2] == (0.5, 0.5) and not np.array_equal(e_run[2][1], e_run[1][1])
    assert not any(np.array_equal(th, e_run[1][1]) and l_run[e][0] == 1.0 for e, (_, th, _) in enumerate(e_run))
    np.testing.assert_array_equal(e_run[2][1], e_ref[3][1])  # the third candidate, as in the reference
    # the plant ran each engagement at the selected load: the load signal never left 0.5 from the
    # faulted pre-test's reset to the next full-load engagement's reset
    _, cmd = run.signal(cs.LOAD_SCALE)
    full_starts = [j0 for e, (j0, _, _) in enumerate(e_run) if l_run[e][0] == 1.0]
    assert np.all(cmd[e_run[1][0]: full_starts[0]] == 0.5)
    c = run.task_counters["profile"]
    assert c["unsafe_reduced_load_engagements"] >= 1 and c["exceptions"] == 0
    assert _learner_values(run, "learn.pretest_unsafe[1]")[1] == _learner_values(ref, "learn.pretest_unsafe[1]")[1] + 1
    assert _learner_values(run, "learn.trials[1]")[1] == _learner_values(ref, "learn.trials[1]")[1] == 0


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
    run, _ = _run(tmp_path, "ga", scenario={"duration_s": 5.0}, profile={"n_engagements": 4}, sensor_faults=faults,
                  learner={"pretest": False})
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
    ("pretest_load_factor = 0.5", "pretest_load_factor = 0.0", "task[1].ga.pretest_load_factor",
     "factor must be in (0, 1], got 0.0"),
    ("pretest_load_factor = 0.5", "pretest_load_factor = 1.5", "task[1].ga.pretest_load_factor",
     "factor must be in (0, 1], got 1.5"),
    ("pretest_load_factor = 0.5", "pretest_load_factor = nan", "task[1].ga.pretest_load_factor",
     "factor must be in (0, 1], got nan"),
    ("pretest = true", 'pretest = "yes"', "task[1].ga.pretest", "expected true or false, got 'yes'"),
])
def test_a_bad_method_or_key_is_refused_by_key_with_exit_2(tmp_path, old, new, key, words):
    r = run_edited_scenario(tmp_path, "clutch_ga.toml", old, new)
    assert r.returncode == 2, r.stderr
    assert f"key '{key}'" in r.stderr and words in r.stderr, r.stderr
    assert not (tmp_path / "run").exists()


def test_a_bad_pgpe_pretest_factor_is_refused_by_key_with_exit_2(tmp_path):
    r = run_edited_scenario(tmp_path, "clutch_pgpe.toml", "pretest = false", "pretest = true\npretest_load_factor = -0.5")
    assert r.returncode == 2, r.stderr
    assert "key 'task[1].pgpe.pretest_load_factor'" in r.stderr and "got -0.5" in r.stderr, r.stderr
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
