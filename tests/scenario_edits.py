"""Run a shipped scenario with one text edit through ``rtctl run`` (for the bad-input tests)."""

import subprocess
import sys
from pathlib import Path

from rtctl.rig.scenario import scenario_path

REPO = Path(__file__).resolve().parent.parent


def run_edited_scenario(tmp_path: Path, scenario: str, old: str, new: str) -> subprocess.CompletedProcess:
    """``rtctl run`` of ``scenario`` with ``old`` replaced by ``new`` (which must occur), output in tmp_path/run."""
    text = Path(scenario_path(scenario)).read_text()
    assert old in text, f"{old!r} is not in {scenario}"
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(old, new))
    return subprocess.run([sys.executable, "-m", "rtctl", "run", str(bad), "--out", str(tmp_path / "run")],
                          capture_output=True, text=True, cwd=REPO, timeout=120, check=False)
