"""Screenshot an HTML file (e.g. a run's report.html) in headless Chromium (not part of the tests).

Needs Debian's chromium (``apt-get install chromium``). The browser runs with a fresh profile
and no background networking (the machine has no outside network), reads the file from disk
(``file://``) and writes a PNG of the full page height up to ``--height``.

    python tools/screenshot_html.py runs/<run>/report/report.html -o /tmp/report.png
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--hide-scrollbars", "--force-device-scale-factor=1",
]


def screenshot(html: Path, out: Path, width: int = 1300, height: int = 4000, timeout_s: float = 120.0) -> Path:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        raise SystemExit("chromium not found (Debian: apt-get install chromium)")
    with tempfile.TemporaryDirectory(prefix="rtctl-chromium-") as profile:
        cmd = [exe, *FLAGS, f"--user-data-dir={profile}", f"--window-size={width},{height}",
               f"--screenshot={out.resolve()}", html.resolve().as_uri()]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if proc.returncode != 0 or not out.is_file():
        raise SystemExit(f"chromium failed (exit {proc.returncode}): {proc.stderr.strip()[-800:]}")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("html", type=Path)
    p.add_argument("-o", "--output", type=Path, required=True, help="PNG to write")
    p.add_argument("--width", type=int, default=1300)
    p.add_argument("--height", type=int, default=4000)
    a = p.parse_args(argv)
    if not a.html.is_file():
        raise SystemExit(f"{a.html}: no such file")
    out = screenshot(a.html, a.output, a.width, a.height)
    print(f"{out}: {out.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
