import os

import numpy as np
import pytest

# render_mode="human" (Gymnasium's checker opens every render mode an env declares): headless on purpose
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
# the compile cache of the tests (and of the processes they start) is the checkout's own, never the user's
# ~/.cache: a test run neither reads a cache the user's runs wrote nor writes into it
os.environ.setdefault(
    "DOPCBF_CACHE_DIR",
    os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".pytest_cache", "dopcbf_gym"),
)  # before the package is imported: it fixes its cache folder at import


@pytest.fixture
def model():
    from dopcbf_gym.model import ACCModel, VehicleParams  # imported after the cache folder is set

    return ACCModel(VehicleParams())


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
