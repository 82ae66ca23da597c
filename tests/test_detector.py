import pytest

from sas_service.core.detector import DetectorParams, singularity_alarm
from sas_service.core.errors import ParameterError

PAPER = DetectorParams(a1=0.25, a2=0.16, b=0.65)


@pytest.mark.parametrize(
    ("q5", "q5_dot", "expected"),
    [
        (0.30, 5.0, False),  # far, even if fast
        (0.20, 0.5, False),  # between a2 and a1, slow: alarm delayed
        (0.20, 0.7, True),  # between a2 and a1, fast
        (-0.20, -0.7, True),  # signs do not matter
        (0.15, 0.0, True),  # near: always
        (-0.05, 0.0, True),
        (0.25, 0.65, True),  # thresholds are inclusive
    ],
)
def test_eq5_truth_table(q5, q5_dot, expected):
    assert singularity_alarm(q5, q5_dot, PAPER) is expected


def test_thresholds_are_validated():
    with pytest.raises(ParameterError, match="a2 < a1"):
        DetectorParams(a1=0.1, a2=0.2)
    with pytest.raises(ParameterError, match="detector.b"):
        DetectorParams(b=0.0)
