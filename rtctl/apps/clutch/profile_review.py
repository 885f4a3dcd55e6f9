"""What a run of open-loop profile engagements (GA, PGPE, IO, 2L-ILC in the runtime:
:mod:`rtctl.apps.clutch.profile_task`, :mod:`rtctl.apps.clutch.io_runtime`) adds to the run summary and the lockstep comparison
(a :class:`rtctl.registry.RunReview`, registered in :mod:`rtctl.apps.clutch.registry`). Reduced-load
safety pre-tests (the record's ``clutch.prec.load_scale[1]`` < 1) are counted apart from the
full-load engagements."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rtctl.apps.clutch import signals as cs


def _group(run):
    return next((g for g in run.signals.values() if cs.prec("count") in g.values), None)


def profile_engagements(run) -> list[dict[str, Any]]:
    """One dict per scored engagement: its record fields and the profile it ran with."""
    g = _group(run)
    if g is None:
        return []
    count = g[cs.prec("count")]
    phase = g[cs.PROFILE_PHASE]
    from rtctl.apps.clutch.profile_task import PH_PRE

    starts = np.flatnonzero((phase[1:] == PH_PRE) & (phase[:-1] != PH_PRE)) + 1
    if phase.size and phase[0] == PH_PRE:
        starts = np.r_[0, starts]
    latched = [n for n in g.values if n.startswith(("clutch.profile.", "clutch.io.", "clutch.ilc."))]
    out = []
    for e in range(int(count[-1]) if count.size else 0):
        k = int(np.flatnonzero(count >= e + 1)[0])
        rec = {f: float(g[cs.prec(f)][k]) for f, _ in cs.PREC_FIELDS}
        rec = {f: (None if v == cs.NOT_OBSERVED and f in ("max_jerk", "eng_time", "t_contact") else v) for f, v in rec.items()}
        # the load it ran at (< 1: a reduced-load safety pre-test); 1 where the task does not select one
        rec["load_scale"] = float(g[cs.PREC_LOAD_SCALE][k]) if cs.PREC_LOAD_SCALE in g.values else 1.0
        if e < starts.size:  # what the engagement ran with (the task's latched signals)
            rec["params"] = {n.split(".", 2)[2]: float(g[n][starts[e]]) for n in latched}
        out.append(rec)
    return out


def _log_rewards(run, diagnostic: str = "last_log_reward[1]") -> list[float]:
    """The learner's ``diagnostic`` after each engagement (ln reward; the 2L-ILC's tracking rms)."""
    for g in run.signals.values():
        for name in g.values:
            pre = name[: -len(diagnostic)]
            if name.endswith("." + diagnostic) and pre + "for_engagement[1]" in g.values:  # a learner's
                n, v = g[pre + "for_engagement[1]"], g[name]
                by = {int(a) - 1: float(b) for a, b in zip(n, v) if a > 0}
                return [by[e] for e in sorted(by)]
    return []


class ProfileReview:
    name = "clutch-profile"

    def applies(self, run) -> bool:
        return _group(run) is not None

    def summary_lines(self, run) -> list[str]:
        engs = profile_engagements(run)
        unsafe = sum(1 for e in engs if e["unsafe"])
        div = sum(1 for e in engs if e["diverged"])
        lines = [f"profile engagements: {len(engs)} scored, {unsafe} unsafe ({div} diverged)"]
        pre = [e for e in engs if e["load_scale"] < 1.0]
        if pre:
            full = [e for e in engs if e["load_scale"] >= 1.0]
            lines.append(f"reduced-load pre-tests (load {pre[0]['load_scale']:g}, not trials): {len(pre)} run, "
                         f"{sum(1 for e in pre if e['unsafe'])} unsafe; full-load engagements: {len(full)}, "
                         f"{sum(1 for e in full if e['unsafe'])} unsafe")
        jerk = [e["max_jerk"] for e in engs if e["max_jerk"] is not None]
        ent = [e["eng_time"] for e in engs if e["eng_time"] is not None]
        if jerk and ent:
            m = min(5, len(jerk), len(ent))
            lines.append(f"max |jerk| [1/s²]: first {m} median {np.median(jerk[:m]):.1f}, last {m} median "
                         f"{np.median(jerk[-m:]):.1f}; engagement time [s]: first {np.median(ent[:m]):.3f}, "
                         f"last {np.median(ent[-m:]):.3f}")
        lr = _log_rewards(run)
        if pre and len(lr) == len(engs):  # a safe pre-test scores nothing: the candidate's score comes with its trial
            lr = [v for v, e in zip(lr, engs) if e["load_scale"] >= 1.0 or e["unsafe"]]
        lr = [v for v in lr if math.isfinite(v)]
        if lr:
            m = min(5, len(lr))
            lines.append(f"ln reward (B.5): first {m} mean {np.mean(lr[:m]):.2f}, last {m} mean {np.mean(lr[-m:]):.2f}, "
                         f"best {max(lr):.2f}")
        rf = [v for v in _log_rewards(run, "rms_fill[bar]") if math.isfinite(v)]
        rs = [v for v in _log_rewards(run, "rms_slip[1]") if math.isfinite(v)]
        if rf and rs:
            m = min(5, len(rf), len(rs))
            lines.append(f"2L-ILC tracking rms: fill [bar] first {rf[0]:.3f}, last {m} median {np.median(rf[-m:]):.3f}; "
                         f"slip first {m} mean {np.mean(rs[:m]):.3f}, last {m} mean {np.mean(rs[-m:]):.3f}")
        return lines

    def verdict(self, run) -> dict[str, Any]:
        engs = profile_engagements(run)
        pre = [e for e in engs if e["load_scale"] < 1.0]
        return {"engagements": len(engs), "unsafe": sum(1 for e in engs if e["unsafe"]),
                "diverged": sum(1 for e in engs if e["diverged"]), "pretests": len(pre),
                "pretest_unsafe": sum(1 for e in pre if e["unsafe"]),
                "full_load_unsafe": sum(1 for e in engs if e["unsafe"] and e["load_scale"] >= 1.0)}

    def verdict_items(self, run) -> list:
        """Engagements were scored and no task raised (unsafe engagements are part of a
        model-free search: scored and discarded, not a failed run)."""
        from rtctl.rig.verdict import VerdictItem

        engs = profile_engagements(run)
        exc = sum(int(c.get("exceptions", 0)) for c in run.task_counters.values() if isinstance(c, dict))
        return [VerdictItem("profile engagements", len(engs) > 0 and exc == 0,
                            f"{len(engs)} scored, {sum(1 for e in engs if e['unsafe'])} unsafe, {exc} task exceptions")]

    def records(self, run) -> list[dict[str, Any]]:
        return profile_engagements(run)


REVIEW = ProfileReview()
