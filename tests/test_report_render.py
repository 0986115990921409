"""The HTML report renders in headless Chromium (issue 6): screenshot taken, checked non-blank."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib import image

sys.path.insert(0, str(Path(__file__).resolve().parent / "helpers"))


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.ros  # starts chromium (fast tier: -m "not ros")
@pytest.mark.skipif(
    CHROMIUM is None, reason="chromium not installed (scripts/install-test-deps.sh installs it as root)"
)
def test_report_renders_in_headless_chromium(tmp_path, reference_report):
    html = reference_report  # reference and withdraw runs (shared, tests/conftest.py)
    shot = tmp_path / "shot.png"
    profile = tmp_path / "profile"
    cmd = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={profile}",
        "--hide-scrollbars",
        "--window-size=1280,2400",
        f"--screenshot={shot}",
        html.resolve().as_uri(),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert shot.is_file(), res.stderr[-2000:]
    pixels = image.imread(shot)[..., :3]
    assert pixels.shape[0] >= 2000 and pixels.shape[1] >= 1200
    # non-blank: text and figures give many distinct colours and dark pixels
    assert pixels.std() > 0.05
    assert (pixels.mean(axis=2) < 0.3).mean() > 0.001, "no dark (text) pixels"
    assert len(np.unique((pixels * 255).astype(np.uint8).reshape(-1, 3), axis=0)) > 50
