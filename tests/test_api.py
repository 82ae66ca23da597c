"""docs/api.md: its example runs as printed, and what it commands keeps the robot's bounds."""

import re
from pathlib import Path

import numpy as np

from sas_base.config import load_bounds

DOC = Path(__file__).resolve().parents[1] / "docs" / "api.md"


def test_the_embedding_example_runs_and_its_commands_keep_the_bounds():
    (code,) = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    commands = []
    code = code.replace(
        "    send_to_robot = out.command.q",
        "    send_to_robot = out.command.q\n    commands.append(send_to_robot.copy())"
        "\n    deviations.append(float(np.abs(out.phi).max()))",
    )
    deviations = []
    namespace = {"commands": commands, "deviations": deviations}
    exec(compile(code, str(DOC), "exec"), namespace)  # noqa: S102 - the documented example
    refs, out = namespace["refs"], namespace["out"]
    assert len(commands) == len(refs) > 1000  # the whole line, no stop
    assert not out.status.stops
    q = np.array(commands)
    qd, qdd = np.diff(q, axis=0) / 0.002, np.diff(q, n=2, axis=0) / 0.002**2
    bounds = load_bounds("paper")
    assert (qd <= bounds.qd_upper).all() and (qd >= bounds.qd_lower).all()
    assert (qdd <= bounds.qdd_upper).all() and (qdd >= bounds.qdd_lower).all()
    # the SAS did act near the singularity, and gave the orientation back by the end
    assert max(deviations) > np.radians(0.5) and deviations[-1] < max(deviations)
    from sas_base.reference_checks import check_pair

    assert all(check_pair(a, b, 0.002) is None for a, b in zip(refs, refs[1:], strict=False))
