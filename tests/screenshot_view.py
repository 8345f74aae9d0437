"""Take the README's screenshot of the live view: ``python -m tests.screenshot_view docs/img/view-live-example3.png``.

Runs ``auvfleet run example3 --view --speed 4`` over Zenoh processes, opens the page in
headless Chromium (Debian's, driven by Playwright, as tests/test_view_browser.py does),
waits until virtual time has passed ``--at`` seconds, and saves the page as a small
palette PNG. Every process it starts is stopped by its pid.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

from .test_view_browser import CHROMIUM, FLAGS, _goto, _read_url


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--at", type=float, default=40.0, help="virtual time of the shot (s)")
    args = parser.parse_args()
    from PIL import Image
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.Popen(
            [sys.executable, "-m", "auvfleet.cli", "run", "example3", "--view", "--speed", "4", "--out",
             str(Path(tmp) / "run"), "--no-plots"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
            start_new_session=True,
        )
        try:
            url = _read_url(proc, [], 60)
            with sync_playwright() as pw:
                browser = pw.chromium.launch_persistent_context(
                    str(Path(tmp) / "profile"), executable_path=CHROMIUM, args=FLAGS, headless=True,
                    viewport={"width": 1100, "height": 640},
                )
                try:
                    page = browser.new_page()
                    _goto(page, url)
                    page.wait_for_function(f"+document.body.dataset.t > {args.at}", timeout=120_000)
                    page.screenshot(path=str(Path(tmp) / "shot.png"))
                finally:
                    browser.close()
            proc.wait(timeout=120)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
        shot = Image.open(Path(tmp) / "shot.png").convert("RGB").quantize(colors=96, method=Image.Quantize.MEDIANCUT)
        shot.save(args.out, optimize=True)
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
