import numpy as np
import pytest

import control.sim  # noqa: F401  (chooses the GL backend before anything imports mujoco)


@pytest.fixture(scope="session")
def world():
    from control.sim import PushWorld

    return PushWorld()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
