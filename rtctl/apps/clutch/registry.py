"""The wet clutch's names (see :mod:`rtctl.registry`): strings only, nothing is imported here."""

TASK_TYPES = {
    "clutch_sequencer": "rtctl.apps.clutch.sequencer:TASK_TYPE",
    "clutch_fill": "rtctl.apps.clutch.fill:TASK_TYPE",
    "clutch_slip": "rtctl.apps.clutch.slip:TASK_TYPE",
    "learning_supervisor": "rtctl.apps.clutch.supervisor:TASK_TYPE",
    "clutch_profile": "rtctl.apps.clutch.profile_task:TASK_TYPE",
    "clutch_io_plan": "rtctl.apps.clutch.io_runtime:TASK_TYPE",
    "clutch_ilc": "rtctl.apps.clutch.ilc_runtime:TASK_TYPE",
}
METRIC_KINDS = {"clutch_engagements": "rtctl.apps.clutch.campaign_metrics:KIND"}
REPRODUCE_CASES = {
    "clutch-2l": "rtctl.apps.clutch.reproduce_2l",
    "clutch-fill-certify": "rtctl.apps.clutch.reproduce_fill_certify",
    "clutch-learning": "rtctl.apps.clutch.reproduce_learning",
}
BENCHES = {"clutch": "rtctl.apps.clutch.bench", "clutch-slip": "rtctl.apps.clutch.bench_slip"}
COMMAND_MODULES = ["rtctl.apps.clutch.identify_cli"]
RUN_REVIEWS = ["rtctl.apps.clutch.review:REVIEW", "rtctl.apps.clutch.profile_review:REVIEW"]
