"""What a wet-clutch run adds to the run summary, the verdict and the lockstep comparison
(a :class:`rtctl.registry.RunReview`, registered in :mod:`rtctl.apps.clutch.registry`)."""

from __future__ import annotations

from typing import Any

from rtctl.apps.clutch.metrics import constraint_check, engagement_lines, engagements, is_clutch_run


class ClutchReview:
    name = "clutch"

    def applies(self, run) -> bool:
        return is_clutch_run(run)

    def summary_lines(self, run) -> list[str]:
        return engagement_lines(run)

    def verdict(self, run) -> dict[str, Any]:
        """Engagements completed/aborted, the sequencer's stale-input counts, (5.34)/(5.36) violations."""
        engs = engagements(run)
        seq = next((c for c in run.task_counters.values() if "stale_reads" in c), {})
        c = constraint_check(run)
        return {"completed": sum(not e.faults for e in engs), "aborted": sum(bool(e.faults) for e in engs),
                "faults": [e.faults for e in engs], "stale_reads": seq.get("stale_reads", 0),
                "stale_releases": seq.get("stale_releases", 0), "stale_max_ms": seq.get("stale_max_ms", 0.0),
                "stale_aborts": seq.get("stale_aborts", 0), "violations": c["violations"],
                "nan_samples": c["nan_samples"], "stale_sensor_samples": c["stale_sensor_samples"],
                "stale_sensor_samples_by_signal": c["stale_sensor_samples_by_signal"]}

    def verdict_items(self, run) -> list:
        """Engagements completed out of started (no stale abort), and (5.34)/(5.36) kept."""
        from rtctl.rig.verdict import VerdictItem

        items = []
        seq = next((c for c in run.task_counters.values()
                    if isinstance(c, dict) and "engagements" in c and "stale_aborts" in c), None)
        if seq is not None:
            closed = int(seq.get("engagements", 0))
            started = int(seq.get("engagements_started", closed))
            aborted = int(seq.get("aborted_engagements", 0))
            stale = int(seq.get("stale_aborts", 0))
            # an engagement still running when the run ended is started, not closed: not a failure
            items.append(VerdictItem("engagements", closed > 0 and aborted == 0 and stale == 0,
                                     f"{closed - aborted} of {started} started completed, {aborted} aborted "
                                     f"({stale} stale aborts)" + (f", {started - closed} running at the end" if started > closed else "")))
        c = constraint_check(run)
        items.append(VerdictItem("constraints", c["violations"] == 0 and c["nan_samples"] == 0,
                                 f"{c['violations']} samples outside (5.34)/(5.36) beyond the noise band "
                                 f"(pressure max {c['p_max_bar']:.2f} bar), {c['nan_samples']} NaN samples, "
                                 f"{c['stale_sensor_samples']} stale sensor reads (held or aborted by the sequencer)"))
        return items

    def records(self, run) -> list[dict[str, Any]]:
        return [vars(e) for e in engagements(run)]


REVIEW = ClutchReview()
