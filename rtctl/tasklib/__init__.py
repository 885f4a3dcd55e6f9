"""Task types a scenario can name (``[[task]] type = "..."``).

Each type has a typed config dataclass (parsed from the TOML table, unknown keys rejected)
and a ``build(config) -> Task`` factory. Factories run inside the process that executes the
task's rate group, so solvers are set up there (ros2_control's configure step).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from rtctl.tasklib.burn import BurnConfig, build_burn
from rtctl.tasklib.clutch_fill import ClutchFillConfig, build_fill
from rtctl.tasklib.clutch_sequencer import ClutchSequencerConfig, build_sequencer
from rtctl.tasklib.clutch_slip import ClutchSlipConfig, build_slip
from rtctl.tasklib.epsac_task import EPSACTaskConfig, build_epsac
from rtctl.tasklib.learning_supervisor import LearningSupervisorConfig, build_supervisor
from rtctl.tasklib.hydrostat_tasks import (
    HydroCNMPCConfig,
    HydroDNMPCAgentConfig,
    HydroDNMPCConfig,
    HydroDNMPCMonitorConfig,
    HydroPIDConfig,
    build_cnmpc,
    build_dnmpc,
    build_dnmpc_agent,
    build_dnmpc_monitor,
    build_pid,
)
from rtctl.tasklib.link import LinkConfig, build_link
from rtctl.tasklib.profile import ProfileConfig, build_profile


@dataclass(frozen=True)
class TaskType:
    config_cls: type
    build: Callable
    summary: str


TASK_TYPES: dict[str, TaskType] = {
    "epsac": TaskType(EPSACTaskConfig, build_epsac, "constrained EPSAC controller (thesis section 2.2)"),
    "profile": TaskType(ProfileConfig, build_profile, "piecewise-constant signal generator (set-points, disturbances)"),
    "burn": TaskType(BurnConfig, build_burn, "CPU load of a fixed duration per release (preemption tests)"),
    "clutch_fill": TaskType(ClutchFillConfig, build_fill, "wet-clutch fill: certified explicit EPSAC table + monitor (5.7.3)"),
    "clutch_slip": TaskType(ClutchSlipConfig, build_slip, "wet-clutch slip: NEPSAC on the identified slip model (5.7.3)"),
    "clutch_sequencer": TaskType(ClutchSequencerConfig, build_sequencer, "wet-clutch engagement phases, detection, record (5.7.2)"),
    "learning_supervisor": TaskType(LearningSupervisorConfig, build_supervisor, "learning laws between engagements (alg. 8)"),
    "link": TaskType(LinkConfig, build_link, "signal link (transport stand-in) with optional drop windows"),
    "hydro_dnmpc_agent": TaskType(HydroDNMPCAgentConfig, build_dnmpc_agent,
                                  "one hydrostat DNMPC agent of algorithm 9 (+ its distributed RLS)"),
    "hydro_dnmpc": TaskType(HydroDNMPCConfig, build_dnmpc, "both hydrostat DNMPC agents in one task (sweeps: lemma 6.2.1)"),
    "hydro_dnmpc_monitor": TaskType(HydroDNMPCMonitorConfig, build_dnmpc_monitor,
                                    "theorem 6.2.1 checked in a context shared by two hydrostat agents (eq. 6.8)"),
    "hydro_cnmpc": TaskType(HydroCNMPCConfig, build_cnmpc, "centralised multivariable NEPSAC baseline (hydrostat)"),
    "hydro_pid": TaskType(HydroPIDConfig, build_pid, "sum/ratio decoupled PID pair (6.28-6.31, hydrostat)"),
}
