"""Acceptance 6 (input side): bad scenario files give one line naming the culprit, exit 2."""

import subprocess
import sys
from pathlib import Path

import pytest

from rtctl.rig.scenario import scenario_path

DEFAULT = scenario_path("msd_epsac.toml").read_text()


def _validate(tmp_path: Path, text: str | None, name="s.toml"):
    f = tmp_path / name
    if text is not None:
        f.write_text(text)
    p = subprocess.run([sys.executable, "-m", "rtctl.cli", "validate", str(f)], capture_output=True, text=True)
    return p, f


def test_default_scenario_is_valid(tmp_path):
    p, _ = _validate(tmp_path, DEFAULT)
    assert p.returncode == 0, p.stderr
    assert "ok" in p.stdout


@pytest.mark.parametrize(
    "mutate, culprit",
    [
        (lambda s: s.replace('clock = "real"', 'clock = "real"\nclok = 3'), "scenario.clok"),
        (lambda s: s.replace("duration_s = 10.0", 'duration_s = "ten"'), "scenario.duration_s"),
        (lambda s: s.replace('period_ms = 10.0\noutput = "msd.w[mm]"', 'period_ms = 2.5\noutput = "msd.w[mm]"'), "task[0].period_ms"),
        (lambda s: s.replace("period_ms = 10.0\nmeasurement", "period_ms = 20.0\nmeasurement"), "Ts_s"),
        (lambda s: s.replace('model = "msd_discrete"', 'model = "msd_discrete_typo"'), "plant[0].model"),
        (lambda s: s.replace('type = "epsac"', 'type = "epsacc"'), "task[2].type"),
        (lambda s: s.replace("N2 = 8\nNu", "N2 = 8\nNx = 2\nNu"), "task[2].horizons.Nx"),
        (lambda s: s.replace("N2 = 8\nNu = 1", "N2 = 8\nNu = 9"), "Nu"),
        (lambda s: s.replace('setpoint = "msd.w[mm]"', 'setpoint = "msd.w[cm]"'), "msd.w[cm]"),
        (lambda s: s.replace('output = "msd.n[mm]"', 'output = "msd.w[mm]"'), "produced twice"),
        (lambda s: s.replace("u_min = -1.0", "u_min = 5.0"), "u_min"),
        (lambda s: s + "\n[extra]\nx = 1\n", "extra"),
        (lambda s: s.replace("[task.horizons]", "[task.horizons"), "TOML"),
    ],
)
def test_bad_input_names_the_culprit(tmp_path, mutate, culprit):
    text = mutate(DEFAULT)
    assert text != DEFAULT
    p, f = _validate(tmp_path, text)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert "Traceback" not in p.stderr
    assert culprit in lines[0] and str(f) in lines[0]


def test_period_not_multiple_of_tick_is_explained(tmp_path):
    text = DEFAULT.replace("tick_ms = 1.0", "tick_ms = 3.0")
    p, _ = _validate(tmp_path, text)
    assert p.returncode == 2 and "not an integer multiple of the tick" in p.stderr


def test_missing_file(tmp_path):
    p, f = _validate(tmp_path, None, "absent.toml")
    assert p.returncode == 2 and "not found" in p.stderr and str(f) in p.stderr
    assert "Traceback" not in p.stderr
