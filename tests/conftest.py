import numpy as np
import pytest

from sas_base.config import urdf_path
from sas_base.kinematics import RobotModel


@pytest.fixture(scope="session")
def model() -> RobotModel:
    return RobotModel(urdf_path())


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)
