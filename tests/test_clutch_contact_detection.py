"""Contact detection (the cue of learning law 5.24) against the plant's ground truth
``clutch.contact_true[1]``, at the nominal and the heavy output inertia (8.4 / 28.6 kg m²).

The slip rate at contact scales with 1/J_out, so a slip-rate threshold detected the heavy-load
contact ~0.19 s late; the input-speed dip the sequencer uses is the clutch torque acting on the
speed-controlled input side and does not depend on J_out.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rtctl.apps.clutch.metrics import engagements
from rtctl.apps.clutch.scenarios import clutch_scenario
from rtctl.rig.run import run_scenario
from rtctl.runtime.recorder import load_run

ROOT = Path(__file__).resolve().parent.parent
TABLE = ROOT / "tables" / "clutch_fill_runtime.npz"
CONVERGED = {"p_wid[s]": 0.074, "p_low[bar]": 4.4, "s_init[1]": 0.994, "s_dot_init[1/s]": -0.2}  # nominal run's end
MAX_DELAY_S = 0.010  # |detected - true contact|


@pytest.mark.parametrize("J_out", [8.4, 28.6])
def test_contact_detected_within_10ms_of_ground_truth_at_both_inertias(tmp_path, J_out):
    scen = clutch_scenario(clock="sim", n_engagements=3, plant={"J_out_kgm2": J_out}, initial=CONVERGED,
                           table=str(TABLE), output_dir=str(tmp_path))
    r = run_scenario(scen, run_dir=tmp_path / "run")
    assert r.ok
    data = load_run(r.result.run_dir)
    g = data.signals["g1ms"]
    t, contact = g.t_s, g["clutch.contact_true[1]"] > 0.5
    engs = engagements(data)
    assert len(engs) == 3
    for e in engs:
        after = np.flatnonzero(contact & (t >= e.t_start_s))
        assert after.size, f"engagement {e.index}: the plant never made contact"
        t_true = t[after[0]] - e.t_start_s
        assert np.isfinite(e.t_contact_s), f"engagement {e.index}: contact not detected (true {t_true:.3f} s)"
        assert abs(e.t_contact_s - t_true) <= MAX_DELAY_S, (e.index, e.t_contact_s, t_true)
