"""A real headless browser (Debian's chromium, installed by .ci/run) for the HTML reports."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

from helpers.system import missing

# Records script errors, images that failed to decode and table rows into the DOM.
_PROBE = (
    "<script>window.__errors=[];window.onerror=function(m){window.__errors.push(m)};"
    "window.addEventListener('load',function(){var bad=[].filter.call(document.images,"
    "function(i){return !(i.complete&&i.naturalWidth>0)}).length;"
    "document.body.setAttribute('data-probe','images='+document.images.length+';broken='+bad+"
    "';errors='+window.__errors.length+';rows='+document.querySelectorAll('tr').length);});"
    "</script>"
)


def chromium() -> str:
    """The browser's path; without one the test is skipped (a failure under CI: `helpers.system`)."""
    browser = (shutil.which("chromium") or shutil.which("chromium-browser")
               or shutil.which("google-chrome"))
    if browser is None:
        missing("chromium", "no chromium, chromium-browser or google-chrome on PATH (.ci/run "
                "installs Debian's chromium)")
    return browser


def _flags(tmp_path: Path) -> list[str]:
    return ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=5000"]


def render(page: str, tmp_path: Path) -> tuple[dict[str, str], str]:
    """Load `page` (HTML text) with the probe; return the probe's counts (images, broken,
    errors, rows) and the rendered DOM."""
    probe_page = tmp_path / "probe.html"
    probe_page.write_text(page.replace("<head>", "<head>" + _PROBE, 1))
    dom = subprocess.run([chromium(), *_flags(tmp_path), "--dump-dom", probe_page.as_uri()],
                         capture_output=True, text=True, timeout=120).stdout
    found = re.search(r'data-probe="([^"]*)"', dom)
    assert found, dom[:500]
    return dict(kv.split("=") for kv in found.group(1).split(";")), dom


def screenshot_ink(html: Path, tmp_path: Path) -> float:
    """The fraction of dark pixels in a 1280 x 2000 screenshot of the page at `html`."""
    import matplotlib.image

    shot = tmp_path / "shot.png"
    subprocess.run([chromium(), *_flags(tmp_path), f"--screenshot={shot}",
                    "--window-size=1280,2000", html.as_uri()], capture_output=True, timeout=120)
    img = matplotlib.image.imread(shot)
    return float(np.mean(np.any(img[..., :3] < 0.5, axis=-1)))
