"""Live view check: ``rtctl run --rerun-connect`` into a headless rerun viewer, screenshots of every tab.

Not part of the tests (needs a software Vulkan rasterizer: Debian ``mesa-vulkan-drivers``,
lavapipe). The viewer is spawned headless, listening on 127.0.0.1 only; the run streams to it
while it goes (a screenshot is taken mid-run), then the viewer is asked which entities it
received and which blueprint it shows, and every tab is screenshotted.

    python tools/rerun_live_check.py [SCENARIO] --duration 6 --clock real --out-dir /tmp/live
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run from a source checkout (python tools/rerun_live_check.py)
LVP = Path("/usr/share/vulkan/icd.d/lvp_icd.x86_64.json")


def _screenshot(viewer, path: Path, tries: int = 4) -> None:
    """viewer.save_screenshot, tried again when the software rasterizer misses its frame
    deadline (lavapipe on a loaded machine: "PollError: The requested Wait timed out"; the
    viewer then drops the request)."""
    for k in range(1, tries + 1):
        try:
            viewer.save_screenshot(str(path))
            return
        except ConnectionError as exc:
            if k == tries:
                raise
            print(f"rerun_live_check: screenshot {path.name} failed ({str(exc).splitlines()[0]}); try {k + 1} of {tries}",
                  file=sys.stderr)
            time.sleep(2.0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario", nargs="?")
    p.add_argument("--duration", type=float, default=6.0)
    p.add_argument("--clock", choices=["real", "sim"], default="real")
    p.add_argument("--out-dir", type=Path, default=Path(tempfile.mkdtemp(prefix="rtctl-live-")))
    a = p.parse_args(argv)
    import rerun as rr
    import rerun.blueprint as rrb

    if "VK_ICD_FILENAMES" not in os.environ and LVP.is_file():
        os.environ["VK_ICD_FILENAMES"] = str(LVP)
    a.out_dir.mkdir(parents=True, exist_ok=True)
    port = _free_port()
    viewer = rr.Viewer.spawn(headless=True, port=port, hide_welcome_screen=True, extra_args=["--bind", "127.0.0.1"])
    shots = []
    try:
        run_dir = a.out_dir / "run"
        cmd = [sys.executable, "-m", "rtctl", "run", *([a.scenario] if a.scenario else []), "--clock", a.clock,
               "--duration", str(a.duration), "--out", str(run_dir), "--rerun-connect", viewer.url, "-q"]
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        if a.clock == "real":  # mid-run: once the recording has a few drains behind it
            from rtctl.runtime.mcap_reader import load_recording as _load

            t_end = time.monotonic() + a.duration + 60
            while proc.poll() is None and time.monotonic() < t_end:
                try:
                    if _load(run_dir / "run.mcap").end_s >= a.duration / 2:
                        break
                except (ValueError, OSError):
                    pass
                time.sleep(0.3)
            time.sleep(1.0)
            if proc.poll() is None:
                _screenshot(viewer, a.out_dir / "live_mid_run.png")
                shots.append("live_mid_run.png")
        out, err = proc.communicate(timeout=a.duration + 120)
        if proc.returncode != 0:
            print(err, file=sys.stderr)
            return 1
        time.sleep(2.0)
        schema = viewer.get_recording_schema(paths_only=True, max_entities=10000)
        bp = viewer.get_blueprint()
        tabs = _tab_names(bp.blueprint)
        from rtctl.runtime.mcap_reader import load_recording
        from rtctl.viz.rerun_view import blueprint, recording_plan

        plan, _, _ = recording_plan(load_recording(run_dir / "run.mcap"))
        # activate each tab in turn (same application, a blueprint with active_tab) and screenshot it
        full = blueprint(plan.signals, {g: i.tasks for g, i in plan.groups.items()})
        names = [c.name for c in full.root_container.contents] if hasattr(full, "root_container") else tabs
        ctl = rr.RecordingStream("rtctl", recording_id=run_dir.name)
        ctl.connect_grpc(viewer.url)
        for k, name in enumerate(names):
            bpi = blueprint(plan.signals, {g: i.tasks for g, i in plan.groups.items()})
            bpi.root_container.active_tab = k  # by index: names only match views, not containers
            ctl.send_blueprint(bpi, make_active=True)
            ctl.flush(timeout_sec=5)
            time.sleep(2.5)
            f = f"tab_{name}.png"
            _screenshot(viewer, a.out_dir / f)
            shots.append(f)
        ctl.disconnect()
        entities = sorted(e.entity_path for e in schema.entities)
        print(json.dumps({"viewer": viewer.url, "run_dir": str(run_dir), "entities": len(entities),
                          "signal_entities": [e for e in entities if e.startswith("/signals/")],
                          "timing_entities": len([e for e in entities if e.startswith("/timing/")]),
                          "tabs": tabs or names, "screenshots": [str(a.out_dir / s) for s in shots]}, indent=1))
    finally:
        viewer.quit()
    return 0


def _tab_names(bp: dict) -> list[str]:
    """Names of the containers/views in a viewer blueprint JSON (best effort)."""
    names: list[str] = []

    def walk(x):
        if isinstance(x, dict):
            for k, v in x.items():
                if k in ("name", "display_name") and isinstance(v, str):
                    names.append(v)
                walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)

    walk(bp)
    return names


if __name__ == "__main__":
    sys.exit(main())
