"""Meshcat in a real browser: a run's replay.html, opened in headless
Chromium, shows the robot (and the skeleton beside it)."""

import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

from icub_teleop.app.meshcat_viz import offline_meshcat
from icub_teleop.app.run import run_scenario
from icub_teleop.app.run_folder import atomic_write_bytes
from icub_teleop.app.scenario import load_scenario


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    pytest.skip("no Chromium found (Debian: apt-get install chromium; .ci/run installs it)")


def _screenshot(browser, html: Path, png: Path, attempts: int = 2):
    """Headless Chromium's screenshot of html. Chromium starved of CPU now
    and then never exits (2 of 3 screenshots with both cores busy; the same
    page takes 12-20 s alone), so `make test` runs this test alone (marker
    `browser`); a hung browser is killed after 120 s and started once more
    with a fresh profile; a second hang fails the test."""
    for attempt in range(attempts):
        with tempfile.TemporaryDirectory() as profile:
            try:
                subprocess.run(
                    [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                     "--no-first-run", "--disable-background-networking",
                     "--disable-component-update", "--disable-sync",
                     f"--user-data-dir={profile}", "--window-size=800,600",
                     "--virtual-time-budget=10000", f"--screenshot={png}", html.as_uri()],
                    check=True, capture_output=True, timeout=120)
                break
            except subprocess.TimeoutExpired:
                if attempt == attempts - 1:
                    raise
    from PIL import Image

    return np.asarray(Image.open(png).convert("RGB"), dtype=float)


@pytest.mark.slow
@pytest.mark.browser
def test_replay_html_shows_the_robot(tmp_path):
    browser = _chromium()
    sc = load_scenario("squat")
    sc.duration_s = 1.0
    sc.log.plots = False
    s = run_scenario(sc, tmp_path / "run", progress=False, record_html=True)
    assert s["completed"]
    html = tmp_path / "run" / "replay.html"
    assert html.stat().st_size > 100_000  # the meshes are embedded
    # an empty scene, the same way, for comparison
    empty = offline_meshcat()
    atomic_write_bytes(tmp_path / "empty.html", empty.StaticHtml().encode())

    shot = _screenshot(browser, html, tmp_path / "replay.png")
    blank = _screenshot(browser, tmp_path / "empty.html", tmp_path / "empty.png")
    assert shot.std() > 5.0  # not a blank page
    diff = np.abs(shot - blank).max(axis=2)
    assert np.mean(diff > 30) > 0.01  # at least 1 % of the pixels changed
    # the robot's light grey covers are there (the empty scene has none)
    grey = np.all(np.abs(shot - 199) < 25, axis=2)  # rgba 0.78 -> 199
    assert grey.sum() > 500
