import numpy as np
import pytest



@pytest.fixture(scope="session")
def world():
    from control.sim import PushWorld

    return PushWorld()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
