"""``sas-stack`` as a user runs it: real processes, exit codes, trace and summary files."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from sas_base.trace import read_trace


def sas_stack(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "sas_stack.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.fixture(scope="module")
def sas_on(tmp_path_factory):
    folder = tmp_path_factory.mktemp("on")
    trace, summary = folder / "trace.csv", folder / "summary.json"
    run = sas_stack(
        "simulate", "paper-test1", "--sas", "on", "--trace", str(trace), "--summary", str(summary)
    )
    return run, read_trace(trace), json.loads(summary.read_text())


def test_paper_test1_with_sas_holds_every_bound(sas_on):
    run, trace, summary = sas_on
    assert run.returncode == 0, run.stderr
    assert summary["completed"] and summary["violations"] == []
    assert summary["cycles"] == len(trace["tick"])
    for prefix, bound in (("qd", 10.0), ("qdd", 100.0)):
        values = np.array([trace[f"{prefix}{j}"] for j in range(1, 7)])
        assert np.abs(values).max() <= bound
    assert summary["max_position_error_m"] < 1e-6
    assert np.all(trace["gamma"] == 0.0)
    assert 0.5 < summary["max_deviation_deg"] <= 10.0
    assert np.abs(np.degrees([trace["alpha"], trace["beta"]])).max() == pytest.approx(
        summary["max_deviation_deg"]
    )
    assert trace["sd_alarm"].max() == 1
    assert set(trace["lp_status"]) == {"optimal"}


def test_trace_has_the_documented_columns(sas_on):
    _, trace, summary = sas_on
    required = [
        "tick",
        "t",
        "px",
        "py",
        "pz",
        "ref_qw",
        "ref_qx",
        "ref_qy",
        "ref_qz",
        "alpha",
        "beta",
        "gamma",
        "sd_alarm",
        "lp_status",
    ]
    required += [f"{p}{j}" for p in ("q", "qd", "qdd") for j in range(1, 7)]
    assert all(name in trace for name in required)
    for key in (
        "completed",
        "violations",
        "max_abs_qd",
        "max_abs_qdd",
        "max_deviation_deg",
        "max_position_error_m",
        "cycles",
    ):
        assert key in summary
    assert len(summary["max_abs_qd"]) == 6 == len(summary["max_abs_qdd"])


def test_paper_test1_without_sas_stops_at_the_first_violation(tmp_path):
    summary_path = tmp_path / "s.json"
    run = sas_stack("simulate", "paper-test1", "--sas", "off", "--summary", str(summary_path))
    assert run.returncode == 3
    summary = json.loads(summary_path.read_text())
    verdict = summary["verdict"]  # the controller's check, as sas-robot-sim applies it
    assert not verdict["held"] and verdict["kind"] == "violation"
    assert (verdict["joint"], verdict["quantity"], verdict["bound"]) == (4, "acceleration", -100.0)
    assert summary["cycles"] == verdict["tick"]  # the rejected command is not executed
    assert f"joint 4 acceleration {verdict['value']:+.4f}" in run.stderr
    assert f"at tick {verdict['tick']}" in run.stderr


def test_no_stop_keeps_computing_for_comparisons(tmp_path):
    summary_path = tmp_path / "s.json"
    run = sas_stack(
        "simulate", "paper-test1", "--sas", "off", "--no-stop", "--summary", str(summary_path)
    )
    assert run.returncode == 3
    summary = json.loads(summary_path.read_text())
    assert summary["cycles"] == 1314 and summary["verdict"]["tick"] < 1314
    assert summary["max_abs_qd"][3] > 10.0 and summary["max_abs_qdd"][5] > 100.0
    ratio = summary["max_bound_ratio"]
    assert max(ratio["qd_difference"]) > 1.0 and max(ratio["qdd_difference"]) > 1.0


def test_summary_counts_ticks_per_status_and_case(tmp_path):
    summary_path = tmp_path / "s.json"
    args = ["paper-test1", "--sas", "paper", "--bounds", "B1", "--summary", str(summary_path)]
    run = sas_stack("simulate", *args)
    assert run.returncode == 3  # the paper's SAS within B1 on paper-test1: a controlled stop
    s = json.loads(summary_path.read_text())
    statuses = s["sas_status_ticks"]
    # the motion ends 50 ticks (STOP_HOLD_TICKS) after the stop came to rest, before the path's
    assert sum(statuses.values()) == s["cycles"] < 1314
    assert statuses["lp_relaxed"] > 0 and statuses["bound_stop"] == 1 and statuses["stopped"] == 50
    assert s["lp_status_ticks"]["relaxed"] == statuses["lp_relaxed"]
    assert (
        sum(s["lp_case_ticks"].values()) == s["lp_status_ticks"]["optimal"] + statuses["lp_relaxed"]
    )
    assert s["verdict"]["kind"] == "bound_stop" and s["verdict"]["joint"] in (4, 6)
    assert "ticks per SAS status:" in run.stdout and "lp_relaxed" in run.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["simulate", "nope"], "unknown scenario 'nope'"),
        (["simulate", "paper-test1", "--bounds", "B9"], "no bound set 'B9'"),
        (["simulate", "paper-test1", "--sas", "maybe"], "invalid choice: 'maybe'"),
        (["simulate", "paper-test1", "--trace", "/no/such/dir/t.csv"], "does not exist"),
        (["simulate", "/tmp/definitely-missing.toml"], "no such file"),
        (["bench", "--repeat", "0"], "--repeat: must be >= 1"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_input_exits_2_with_one_line(args, message):
    run = sas_stack(*args)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]
    assert "Traceback" not in run.stderr


def test_bad_scenario_file_exits_2(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[path]\npoints = 3\n")
    run = sas_stack("simulate", str(path))
    assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1


def test_bench_reports_figures(tmp_path):
    out = tmp_path / "bench.json"
    run = sas_stack("bench", "--repeat", "1", "--json", str(out))
    assert run.returncode == 0, run.stderr
    report = json.loads(out.read_text())
    for key in ("sas_cycle_us", "lp_us"):
        assert {"p50", "p99", "max"} <= set(report[key])
        assert 0 < report[key]["p50"] <= report[key]["p99"] <= report[key]["max"]
    warm = report["warm_start"]
    assert set(warm) == {"optimal", "primal_feasible", "dual_feasible", "two_phase"}
    assert sum(warm.values()) == pytest.approx(1.0)
    assert warm["optimal"] > 0.9
    assert "p99" in run.stdout


@pytest.mark.parametrize("endpoint", ["garbage", "tcp/garbage", "tcp/127.0.0.1:99999"])
def test_a_bad_listen_endpoint_is_one_line_and_leaves_no_run_folder(tmp_path, endpoint):
    done = sas_stack(
        "run", "paper-test1", "--listen", endpoint, "--runs-dir", str(tmp_path / "runs")
    )
    assert done.returncode == 2
    assert done.stderr.strip() == (
        f"error: --listen {endpoint!r}: not a zenoh endpoint (e.g. tcp/127.0.0.1:7447)"
    )
    assert not (tmp_path / "runs").exists()


def test_a_busy_port_says_to_choose_another_and_leaves_no_run_folder(tmp_path):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        done = sas_stack(
            "run",
            "paper-test1",
            "--no-monitor",
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--runs-dir",
            str(tmp_path / "runs"),
        )
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Address already in use" in lines[0], done.stderr
    assert "choose one with --listen" in lines[0] and ".cargo" not in lines[0]
    assert list((tmp_path / "runs").iterdir()) == []
    assert "run folder" not in done.stdout


def _page(port: int, deadline: float) -> bytes:
    """The page served on 127.0.0.1:``port``, polled until ``deadline`` (b"": none)."""
    import time
    import urllib.request

    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as r:
                return r.read(4096)
        except OSError:
            time.sleep(0.2)
    return b""


def test_view_serves_a_finished_run_to_a_browser_on_loopback(tmp_path):
    import time

    import psutil
    import rerun as rr
    from stack_helpers import free_port

    rec = rr.RecordingStream("sas_stack")
    rec.set_sinks(rr.FileSink(str(tmp_path / "recording.rrd")))
    rec.log("q4", rr.Scalars([1.0]))
    rec.flush()
    del rec
    port = free_port()
    viewer = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sas_stack.cli",
            "view",
            str(tmp_path),
            "--web",
            "--web-port",
            str(port),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        assert b"<html" in _page(port, time.monotonic() + 30).lower()
        tree = [psutil.Process(viewer.pid), *psutil.Process(viewer.pid).children(recursive=True)]
        listening = {
            c.laddr.ip for p in tree for c in p.net_connections("inet") if c.status == "LISTEN"
        }
        assert listening == {"127.0.0.1"}, listening
    finally:
        for child in psutil.Process(viewer.pid).children(recursive=True):
            child.terminate()
        viewer.terminate()
        viewer.wait(10)


def test_view_of_a_folder_without_a_recording_is_one_line(tmp_path):
    done = sas_stack("view", str(tmp_path))
    assert done.returncode == 2 and "no recording.rrd there" in done.stderr
    assert done.stderr.count("\n") == 1


def test_keep_serving_serves_the_recording_after_the_run_until_ctrl_c(tmp_path):
    import signal
    import time

    from stack_helpers import free_port

    port = free_port()
    launcher = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sas_stack.cli",
            "run",
            "paper-test1",
            "--serve-web",
            "--keep-serving",
            "--web-port",
            str(port),
            "--listen",
            f"tcp/127.0.0.1:{free_port()}",
            "--runs-dir",
            str(tmp_path / "runs"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # Ctrl-C on a terminal reaches the whole process group
    )
    try:
        deadline = time.monotonic() + 240
        while not list((tmp_path / "runs").glob("*/summary.json")):
            assert launcher.poll() is None and time.monotonic() < deadline
            time.sleep(0.5)
        assert b"<html" in _page(port, deadline).lower()  # the run is over, the view stays
        assert launcher.poll() is None
    finally:
        os.killpg(launcher.pid, signal.SIGINT)  # Ctrl-C
        try:
            out, err = launcher.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(launcher.pid, signal.SIGKILL)
            raise
    assert launcher.returncode == 0, err
    assert f"serving {next((tmp_path / 'runs').iterdir())}/recording.rrd" in out
