"""The served web view in a real browser: Debian's chromium, headless, with the WebGL renderer
(driven by puppeteer-core, tests/browser/). The robot, Fig. 3 with its bounds and the alarm
table must render: measured on the page's pixels (tests/web_view_checks.py).

Skipped, with the reason, where no chromium, Node.js or puppeteer-core exists (scripts/test
installs puppeteer-core when npm is there; .ci/run installs chromium). With
``SAS_SCREENSHOTS=DIR`` the screenshots are kept there (docs/figures/live-view-*.png).
"""

import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from stack_helpers import free_port
from web_view_checks import complete, measure, read_png

BROWSER_DIR = Path(__file__).parent / "browser"
CHROMIUM = os.environ.get("SAS_CHROMIUM", "/usr/bin/chromium")
SHOOT_FOR = 240  # [s] the browser keeps taking screenshots until the view is complete


def _why_no_browser() -> str | None:
    if not Path(CHROMIUM).is_file():
        return f"no chromium at {CHROMIUM} (Debian: apt-get install chromium; or SAS_CHROMIUM)"
    if shutil.which("node") is None:
        return "no Node.js (node) on PATH to drive the browser"
    if not (BROWSER_DIR / "node_modules" / "puppeteer-core").is_dir():
        return "puppeteer-core is not installed: scripts/setup-browser"
    return None


pytestmark = pytest.mark.skipif(_why_no_browser() is not None, reason=str(_why_no_browser()))


def _lines(stream) -> queue.Queue:
    """The lines of ``stream`` as they come, read on a thread (None at its end)."""
    lines: queue.Queue = queue.Queue()

    def read():
        for line in stream:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=read, daemon=True).start()
    return lines


def _served_url(lines: queue.Queue, after: str, timeout: float = 180.0) -> str:
    """The ``web viewer:`` URL printed after a line starting with ``after``."""
    seen, ready = [], False
    while True:
        line = lines.get(timeout=timeout)
        assert line is not None, f"ended before serving; printed: {''.join(seen)[-2000:]}"
        seen.append(line)
        ready = ready or line.startswith(after)
        if ready and line.startswith("web viewer: "):
            return line.split()[2]


def _stop(process: subprocess.Popen) -> int:
    """Ctrl-C to the process group, as a user ends the serving; its exit code."""
    os.killpg(process.pid, signal.SIGINT)
    try:  # the viewer closes its browser connections first: slow on a loaded machine
        return process.wait(timeout=90)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        raise


def _shoot_until_complete(url: str, out: Path, violation: bool) -> dict:
    """Screenshots of ``url`` until the view is complete; its figures (asserted complete)."""
    browser = subprocess.Popen(
        [
            "node",
            str(BROWSER_DIR / "screenshot.mjs"),
            f"{url}&renderer=webgl",
            str(out),
            str(SHOOT_FOR),
            CHROMIUM,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    figures, missing, info = {}, ["no screenshot"], {}
    try:
        for line in browser.stdout:
            info = json.loads(line)
            figures = measure(read_png(out))
            missing = complete(figures, violation)
            if not missing:
                break
    finally:
        browser.terminate()
        _, stderr = browser.communicate(timeout=30)
    assert info.get("webgl"), f"no WebGL in the browser: {info} {stderr[-500:]}"
    assert not missing, f"after {info.get('shot')} screenshots still missing {missing}: {figures}"
    keep = os.environ.get("SAS_SCREENSHOTS")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        name = "live-view-sas-off.png" if violation else "live-view-sas-on.png"
        shutil.copy(out, Path(keep) / name)
    return figures


def _start(*args) -> tuple[subprocess.Popen, queue.Queue]:
    process = subprocess.Popen(
        [sys.executable, "-m", "sas_stack.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,  # its own group: Ctrl-C reaches the Rerun server too
    )
    return process, _lines(process.stdout)


def test_sas_off_served_after_the_run_shows_the_violation_the_robot_and_the_alarms(tmp_path):
    """`run --serve-web --keep-serving`: the run ends, its recording stays served on loopback;
    the page shows the robot posed, Fig. 3 with its black bounds, the violation's vertical line
    and the alarm table with its ERROR rows."""
    port = free_port()
    process, lines = _start(
        "run",
        "paper-test1",
        "--sas",
        "off",
        "--serve-web",
        "--keep-serving",
        "--listen",
        f"tcp/127.0.0.1:{port}",
        "--runs-dir",
        str(tmp_path / "runs"),
    )
    try:
        url = _served_url(lines, after="serving ")
        assert url.startswith("http://127.0.0.1:"), url
        _shoot_until_complete(url, tmp_path / "off.png", violation=True)
    finally:
        code = _stop(process)
    assert code == 3, code  # the run's own verdict (3: a violation), after Ctrl-C ended serving
