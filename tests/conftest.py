import numpy as np
import pytest

from dopcbf_gym.model import ACCModel, VehicleParams


@pytest.fixture
def model() -> ACCModel:
    return ACCModel(VehicleParams())


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
