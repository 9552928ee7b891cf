"""report.html (and its interactive 3-D view) open in headless Chromium without a console message."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from payloadstl.cli import main

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="Debian's chromium is not installed (apt-get install chromium; .ci/run does)"
)
#: What the browser itself logs in a headless software-GL session (not the page's messages).
BROWSER_NOISE = ("GL Driver Message", "willReadFrequently", "software WebGL", "swiftshader")


def console(page: Path) -> list[str]:
    """The console messages of ``page`` opened in headless Chromium (page scripts run to the end)."""
    assert CHROMIUM is not None
    proc = subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
         "--enable-logging=stderr", "--v=0", "--virtual-time-budget=10000", "--dump-dom", page.as_uri()],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-500:]
    lines = [ln for ln in proc.stderr.splitlines() if ":CONSOLE" in ln]
    return [ln for ln in lines if not any(n in ln for n in BROWSER_NOISE)]


def test_the_console_check_catches_a_page_error(tmp_path):
    bad = tmp_path / "bad.html"
    bad.write_text("<html><body><script>undefinedFunction();</script></body></html>")
    assert any("Uncaught ReferenceError" in ln for ln in console(bad))


def test_a_run_report_renders_cleanly(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "obstacle-on-path", "--set", "duration=8", "--out", str(out)]) == 0
    assert (out / "view3d.html").is_file(), "plotly missing: pip install 'payloadstl[report]'"
    html = (out / "report.html").read_text()
    assert 'iframe src="view3d.html"' in html and "What was flown" in html
    assert console(out / "report.html") == []
    assert console(out / "view3d.html") == []
