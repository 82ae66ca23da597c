"""``sas-stack export RUN_DIR --mcap FILE``: read back with the MCAP ROS 2 decoder."""

import json

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from stack_helpers import cli, cli_run

from sas_base.trace import read_trace


def test_a_run_exports_as_ros2_messages_that_read_back(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    done = cli(
        "simulate",
        "paper-test1",
        "--sas",
        "off",
        "--trace",
        str(run_dir / "trace.csv"),
        "--summary",
        str(run_dir / "summary.json"),
    )
    assert done.returncode == 3, done.stderr  # SAS off: joint 4 breaks its bound
    out = tmp_path / "run.mcap"
    done = cli("export", str(run_dir), "--mcap", str(out))
    assert done.returncode == 0, done.stderr
    trace = read_trace(run_dir / "trace.csv")
    messages: dict[str, list] = {}
    with open(out, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for schema, channel, _message, decoded in reader.iter_decoded_messages():
            messages.setdefault(channel.topic, []).append((schema.name, decoded))
    joints = messages["/joint_commands"]
    assert len(joints) == len(trace["t"]) and joints[0][0] == "sensor_msgs/msg/JointState"
    last = joints[-1][1]
    assert list(last.name) == [f"joint_{j}" for j in range(1, 7)]
    np.testing.assert_allclose(last.position, [trace[f"q{j}"][-1] for j in range(1, 7)])
    assert last.header.frame_id == "base_link"
    pose = messages["/tool_pose_nominal"][0][1].pose
    np.testing.assert_allclose(
        [pose.position.x, pose.position.y, pose.position.z], [0.65, 0.83, 1.12], atol=1e-9
    )
    (schema, diag), *_ = messages["/diagnostics"]
    assert schema == "diagnostic_msgs/msg/DiagnosticArray" and diag.status[0].level == 2
    verdict = json.loads((run_dir / "summary.json").read_text())["verdict"]
    assert diag.status[0].message == verdict["message"]


def test_export_of_a_folder_without_a_trace_is_one_line(tmp_path):
    done = cli("export", str(tmp_path), "--mcap", str(tmp_path / "x.mcap"))
    assert done.returncode == 2 and "no trace.csv there" in done.stderr


def test_a_stack_run_exports_the_measured_joints_too(tmp_path):
    """`sas-stack run` keeps the emulator's measured joints (measured.csv): /joint_states."""
    _, run_dir = cli_run(tmp_path, "--no-monitor")
    measured = read_trace(run_dir / "measured.csv")
    out = tmp_path / "run.mcap"
    done = cli("export", str(run_dir), "--mcap", str(out))
    assert done.returncode == 0, done.stderr
    assert "/joint_states" in done.stdout
    states, commands = [], {}
    with open(out, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, decoded in reader.iter_decoded_messages():
            stamp = decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec
            if channel.topic == "/joint_states":
                states.append((stamp, decoded))
            elif channel.topic == "/joint_commands":
                commands[stamp] = decoded
    assert len(states) == len(measured["t"]) > 1000
    np.testing.assert_allclose(states[-1][1].position, [measured[f"q{j}"][-1] for j in range(1, 7)])
    # the measured joints follow the commands (PyBullet's position control, a tick behind)
    near = [
        np.max(np.abs(np.array(s.position) - np.array(commands[stamp].position)))
        for stamp, s in states
        if stamp in commands
    ]
    assert near and float(np.median(near)) < 0.05, float(np.median(near))
