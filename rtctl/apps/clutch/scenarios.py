"""Variants of the wet-clutch scenario (rtctl/scenarios/clutch_2l.toml) for reproductions,
benchmarks and tests: clock, number of engagements, plant conditions, initial parameters and an
optional shadow fill task that solves the same EPSAC online in the same 1 ms group (the
table-vs-online benchmark: same inputs, same memory, timed side by side).
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

from rtctl.rig.scenario import Scenario, parse_scenario, scenario_path

CLUTCH_SCENARIO = scenario_path("clutch_2l.toml")
ENGAGEMENT_BUDGET_S = 2.4  # an engagement, its rest and the handshake take at most this long
FIRST_START_S = 0.5


def clutch_scenario(
    *,
    clock: str = "sim",
    n_engagements: int = 6,
    plant: dict | None = None,
    initial: dict | None = None,
    learner: dict | None = None,
    sequencer: dict | None = None,
    sensor_faults: list | None = None,
    shadow_online: bool = False,
    shadow_generic: bool = False,
    table: str | None = None,
    output_dir: str | None = None,
    name: str | None = None,
) -> Scenario:
    """The default clutch scenario with its duration sized for ``n_engagements``.

    ``shadow_online`` / ``shadow_generic``: a second fill task in the same 1 ms group on the same
    inputs, output not applied, that solves the EPSAC QP online at every release / evaluates
    the table with the generic evaluator (benchmarks: same run, same θ).
    ``table``: another table file (its generated Python: ``<stem>_table.py`` next to it, if any).
    ``initial``: initial learned parameters by learner name (``{"p_wid[s]": 0.074, ...}``);
    ``learner``: other [task.two_level] keys; ``sequencer``: other keys of the sequencer task; ``plant``: plant parameters (temperature_C, ...).
    """
    data = tomllib.loads(Path(CLUTCH_SCENARIO).read_text())
    sc = data["scenario"]
    sc["clock"] = clock
    sc["duration_s"] = FIRST_START_S + ENGAGEMENT_BUDGET_S * n_engagements
    if output_dir is not None:
        sc["output_dir"] = output_dir
    if name is not None:
        sc["name"] = name
    tasks = {t["name"]: t for t in data["task"]}
    tasks["seq"]["n_engagements"] = n_engagements
    tasks["seq"].update(sequencer or {})
    if table is not None:
        tasks["fill"]["table"] = table
        tasks["fill"]["generated"] = "auto"
    if plant:
        data["plant"][0].setdefault("params", {}).update(plant)
    if sensor_faults:
        data["plant"][0]["sensor_faults"] = list(sensor_faults)
    tl = tasks["learn"].setdefault("two_level", {})
    if learner:
        tl.update(learner)
    keys = {"p_wid[s]": "p_wid_s", "p_low[bar]": "p_low_bar", "s_init[1]": "s_init", "s_dot_init[1/s]": "s_dot_init_per_s"}
    for pname, value in (initial or {}).items():
        k = keys[pname]
        lo, hi, _ = tl[k]
        tl[k] = [lo, hi, float(min(max(value, lo), hi))]
    if shadow_online:
        shadow = copy.deepcopy(tasks["fill"])
        shadow.update(name="fill_online", law="online", output="fill_online.i[A]")
        data["task"].insert(data["task"].index(tasks["fill"]) + 1, shadow)
    if shadow_generic:
        shadow = copy.deepcopy(tasks["fill"])
        shadow.update(name="fill_generic", evaluator="generic", generated="", output="fill_generic.i[A]")
        data["task"].insert(data["task"].index(tasks["fill"]) + 1, shadow)
    return parse_scenario(data, str(CLUTCH_SCENARIO))
