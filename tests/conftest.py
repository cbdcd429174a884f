import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="module")
def client():
    """A PyBullet DIRECT client per test module."""
    from twin.world.client import connect_direct, disconnect

    cid = connect_direct()
    yield cid
    disconnect(cid)


@pytest.fixture(scope="module")
def robot(client):
    """The A0509 loaded at the world origin of ``client``."""
    from twin.world.robot import A0509

    return A0509.load(client)
