import numpy as np
import pytest

from sas_service.kinematics import RobotModel
from sas_stack.config import urdf_path


@pytest.fixture(scope="session")
def model() -> RobotModel:
    return RobotModel(urdf_path())


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)
