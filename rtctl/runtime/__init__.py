"""The runtime: rate groups on integer base ticks, two clocks, timing statistics, run directories.

    from rtctl.runtime import RateGroup, Scheduler, SchedulerConfig, load_run

    groups = [RateGroup("fast", 1, tasks=[...], drivers=[...]), RateGroup("slow", 100, tasks=[...])]
    result = Scheduler(SchedulerConfig(duration_s=30.0, clock="real"), groups).run("runs/demo")
    print(format_table(result.stats))
"""

import importlib

# name -> module: imported on first use (PEP 562), so that importing one runtime module (a
# plant ECU process loads rtctl.runtime.driver) does not load the whole scheduler and recorder.
_EXPORTS = {
    "release_time_s": "rtctl.platform.clock", "ticks_for_period": "rtctl.platform.clock",
    "RtOsWarning": "rtctl.platform.rt_os",
    "GroupSignals": "rtctl.runtime.recorder", "RunData": "rtctl.runtime.recorder", "load_run": "rtctl.runtime.recorder",
    "RateGroup": "rtctl.runtime.config", "SchedulerConfig": "rtctl.runtime.config",
    "GroupError": "rtctl.runtime.results", "RunResult": "rtctl.runtime.results",
    "Scheduler": "rtctl.runtime.scheduler",
    "SignalSelect": "rtctl.runtime.selection",
    "SignalPlan": "rtctl.runtime.signal_plan", "build_signal_plan": "rtctl.runtime.signal_plan",
    "GroupStats": "rtctl.runtime.timing", "ReleaseStats": "rtctl.runtime.timing", "TimingStats": "rtctl.runtime.timing",
    "format_table": "rtctl.runtime.timing", "load_stats": "rtctl.runtime.timing",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'rtctl.runtime' has no attribute {name!r}")
