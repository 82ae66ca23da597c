"""Joining a run (docs/wire.md, "Joining a run"): what a planner and the launcher say when a
planner cannot join, with real processes and a real router."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from stack_helpers import free_port, options, run

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "planner" / "examples" / "external_planner.py"
BROKEN = ROOT / "tests" / "broken_planner.py"


def _example(*args, timeout=60):
    return subprocess.run(
        [sys.executable, str(EXAMPLE), *args], capture_output=True, text=True, timeout=timeout
    )


def test_the_example_planner_without_a_router_says_why_in_one_line(tmp_path):
    config = tmp_path / "planner.json5"
    config.write_text(
        json.dumps({"mode": "client", "connect": {"endpoints": [f"tcp/127.0.0.1:{free_port()}"]}})
    )
    done = _example("-c", str(config), "--wait", "1.5")
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot join the run after 1.5 s" in lines[0], done.stderr
    assert "Traceback" not in done.stderr and ".cargo" not in done.stderr


def test_the_example_planner_with_a_bad_config_file_says_which(tmp_path):
    config = tmp_path / "planner.json5"
    config.write_text("{ mode: ")
    done = _example("-c", str(config))
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and str(config) in done.stderr, done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.parametrize(
    ("config", "said"),
    [
        ("{config}", "connected but declared no"),  # its own config, no token: another prefix?
        ("{observer}", "the observer's config connected"),  # the observer's used as a planner's
    ],
)
def test_the_launcher_says_what_it_saw_of_a_planner_that_never_came_alive(tmp_path, config, said):
    shell = f"{sys.executable} {BROKEN} --break no-token -c {config}".replace(
        "{observer}", "$(dirname {config})/observer.json5"
    )
    opts = options(
        tmp_path,
        planner="none",
        planner_command=["sh", "-c", shell],
        startup_timeout=8.0,
        monitor=False,
    )
    result = run(opts)
    assert result.exit_code != 0
    failure = result.summary["failure"]
    assert "planner not alive after 8 s" in failure and said in failure, failure
