"""Run reports: timing/jitter tables, fault and event summaries, PNG plots, HTML and JSON."""
