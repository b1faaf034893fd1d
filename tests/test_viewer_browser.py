"""The served web viewer, looked at in a real headless browser (Chromium, software
rendering): it loads the run and draws the robots.

Needs the distribution's Chromium (``apt install chromium``) and Playwright (a test
extra); where either is missing the test says so and skips.
"""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _colourful(png: Path) -> float:
    """Share of the World panel's pixels in saturated colours (robots, routes): the
    empty viewer is dark grey."""
    import matplotlib.image
    a = matplotlib.image.imread(png)[..., :3]
    h, w = a.shape[:2]
    panel = a[int(0.06 * h):int(0.95 * h), :int(0.59 * w)]
    hi, lo = panel.max(axis=2), panel.min(axis=2)
    return float((((hi - lo) / np.maximum(hi, 1e-6) > 0.5) & (hi > 0.4)).mean())


@pytest.mark.multiprocess
@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium here (apt install chromium)")
def test_served_viewer_shows_the_run_in_chromium(tmp_path):
    sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright is a test extra")
    run = subprocess.Popen([sys.executable, "-m", "swarm", "run", str(ROOT / "scenarios" / "cbaa.toml"),
                            "--out", str(tmp_path / "run"), "--quiet", "--serve-for", "120"],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        url, seen = None, []
        deadline = time.monotonic() + 120
        while url is None and time.monotonic() < deadline:
            line = run.stdout.readline()
            if not line:
                break
            seen.append(line)
            m = re.search(r"serving the recording at (http://\S+)", line)
            url = m.group(1) if m else None
        assert url, "".join(seen)
        shot = tmp_path / "viewer.png"
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=[
                "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                "--ignore-gpu-blocklist"])
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(url)
            share = 0.0
            until = time.monotonic() + 90     # the viewer is ~30 MB of WebAssembly
            while share < 0.005 and time.monotonic() < until:
                time.sleep(2.0)
                page.screenshot(path=str(shot))
                share = _colourful(shot)
            browser.close()
        assert share >= 0.005, f"the World view stayed empty ({share:.4f}); see {shot}"
    finally:
        run.send_signal(signal.SIGINT)        # stop serving
        try:
            run.wait(timeout=30)
        except subprocess.TimeoutExpired:
            run.kill()
            run.wait()
