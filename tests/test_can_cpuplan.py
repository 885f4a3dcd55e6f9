"""The rig's CPU plan (rtctl/rig/cpu_plan.py): rate-monotonic across processes, the 1 ms chain apart."""

from rtctl.rig.cpu_plan import plan_rig

RIG = dict(groups=[("g1ms", 1.0), ("g10ms", 10.0), ("g100ms", 100.0)], ecus=[("clutch", 1.0), ("hydro", 100.0)],
           nodes=[("agent1", 100.0), ("agent2", 100.0)])


def _prio(plan, name):
    return plan.get(name).priority


def test_priorities_are_rate_monotonic_across_every_process():
    plan = plan_rig(**RIG, hub=False, cpus=[0, 1])
    fast = [_prio(plan, n) for n in ("ecu clutch", "g1ms")]
    ten = _prio(plan, "g10ms")
    slow = [_prio(plan, n) for n in ("ecu hydro", "g100ms", "node agent1", "node agent2")]
    assert min(fast) > ten > max(slow)
    assert _prio(plan, "ecu clutch") > _prio(plan, "g1ms")  # the plant side first within the band
    assert _prio(plan, "supervisor") is None  # recording and supervision below every real-time process
    # an I/O thread (owner + 1) stays below the next faster band
    assert _prio(plan, "g100ms") + 1 < ten and ten + 1 < min(fast)


def test_the_1ms_chain_has_the_last_cpu_and_the_rest_shares_the_others():
    plan = plan_rig(**RIG, hub=False, cpus=[0, 1])
    assert plan.get("ecu clutch").cpus == (1,) and plan.get("g1ms").cpus == (1,)
    for n in ("g10ms", "g100ms", "ecu hydro", "node agent1", "supervisor"):
        assert plan.get(n).cpus == (0,)
    line = plan.summary_line()
    assert line.startswith("CPU plan: ") and "CPU 1: ecu clutch FIFO" in line and "supervisor OTHER" in line
    assert plan.as_dict()["expected_load_percent_per_cpu"]["1"] < 70.0


def test_the_hub_is_the_top_of_the_1ms_chain_and_one_cpu_means_no_pinning(monkeypatch):
    from rtctl.rig import cpu_plan as can_cpuplan

    plan = plan_rig(**RIG, hub=True, cpus=[0, 1])
    assert _prio(plan, "hub") > _prio(plan, "ecu clutch") > _prio(plan, "g1ms")
    # hub + ECU + group ~68 % measured: over the chain's budget, the ECU and the hub go to the other CPU
    assert plan.get("g1ms").cpus == (1,) and plan.get("hub").cpus == (0,) and plan.get("ecu clutch").cpus == (0,)
    assert "1 ms chain" in plan.note
    monkeypatch.setitem(can_cpuplan.MEASURED_LOAD, ("transport", 1.0), 10.0)  # a cheap relay would fit
    assert plan_rig(**RIG, hub=True, cpus=[0, 1]).get("hub").cpus == (1,)
    one = plan_rig(**RIG, hub=False, cpus=[0])
    assert all(p.cpus is None for p in one.processes) and _prio(one, "ecu clutch") > _prio(one, "g10ms")
