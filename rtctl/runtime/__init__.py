"""The runtime: rate groups on integer base ticks, two clocks, timing statistics, run directories.

    from rtctl.runtime import RateGroup, Scheduler, SchedulerConfig, load_run

    groups = [RateGroup("fast", 1, tasks=[...], drivers=[...]), RateGroup("slow", 100, tasks=[...])]
    result = Scheduler(SchedulerConfig(duration_s=30.0, clock="real"), groups).run("runs/demo")
    print(format_table(result.stats))
"""

from rtctl.platform.clock import release_time_s, ticks_for_period
from rtctl.runtime.recorder import GroupSignals, RunData, load_run
from rtctl.platform.rt_os import RtOsWarning
from rtctl.runtime.config import RateGroup, SchedulerConfig
from rtctl.runtime.results import GroupError, RunResult
from rtctl.runtime.scheduler import Scheduler
from rtctl.runtime.selection import SignalSelect
from rtctl.runtime.signal_plan import SignalPlan, build_signal_plan
from rtctl.runtime.timing import GroupStats, ReleaseStats, TimingStats, format_table, load_stats

__all__ = [
    "RateGroup",
    "SchedulerConfig",
    "Scheduler",
    "RunResult",
    "GroupError",
    "SignalPlan",
    "SignalSelect",
    "build_signal_plan",
    "ticks_for_period",
    "release_time_s",
    "load_run",
    "RunData",
    "GroupSignals",
    "TimingStats",
    "GroupStats",
    "ReleaseStats",
    "format_table",
    "load_stats",
    "RtOsWarning",
]
