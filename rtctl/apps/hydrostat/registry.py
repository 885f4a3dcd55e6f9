"""The hydrostat's names (see :mod:`rtctl.registry`): strings only, nothing is imported here."""

TASK_TYPES = {
    "hydro_dnmpc_agent": "rtctl.apps.hydrostat.tasks:DNMPC_AGENT_TASK",
    "hydro_dnmpc": "rtctl.apps.hydrostat.tasks:DNMPC_TASK",
    "hydro_cnmpc": "rtctl.apps.hydrostat.tasks:CNMPC_TASK",
    "hydro_pid": "rtctl.apps.hydrostat.tasks:PID_TASK",
    "hydro_dnmpc_monitor": "rtctl.apps.hydrostat.tasks:DNMPC_MONITOR_TASK",
}
METRIC_KINDS = {"hydrostat_events": "rtctl.apps.hydrostat.campaign_metrics:KIND"}
REPRODUCE_CASES = {
    "hydrostat-openloop": "rtctl.apps.hydrostat.reproduce_openloop",
    "hydrostat-dnmpc": "rtctl.apps.hydrostat.reproduce_dnmpc",
}
BENCHES = {"hydrostat": "rtctl.apps.hydrostat.bench"}
