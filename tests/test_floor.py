"""The host's floor under the sync link (sas_stack.run.floor): two real processes over Zenoh."""

import json

from stack_helpers import cli, free_port

from sas_stack.run.floor import measure_floor


def test_the_bare_ping_pong_counts_every_tick_as_answered_or_missed():
    floor = measure_floor(1.0, 500.0, None, None, 0, 0, free_port())
    assert floor.ticks == 500
    # every tick is either a reply in time (a latency sample) or a miss, never both
    assert floor.latency_us["n"] + floor.misses == floor.ticks, floor
    assert 0 < floor.latency_us["p50"] < 2000 and floor.latency_us["max"] <= 2000 + 1, floor


def test_bench_of_the_sync_link_reports_the_floor_beside_the_stack(tmp_path):
    out = tmp_path / "bench.json"
    done = cli(
        "bench",
        "--stack",
        "--link",
        "sync",
        "--seconds",
        "2",
        "--no-monitor",
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        "--json",
        str(out),
        timeout=240,
        cwd=tmp_path,
    )
    assert done.returncode in (0, 3, 4), done.stdout[-2000:] + done.stderr[-2000:]
    assert "floor (bare Zenoh state → reply" in done.stdout, done.stdout
    report = json.loads(out.read_text())
    assert report["floor_ticks"] >= 500 and 0 <= report["floor_miss_percent"] <= 100
    assert report["stack_miss_percent"] == 100 * report["deadline_miss_fraction"]
