"""Shared fixtures: a PyBullet client per test module, and capture of C-level output."""

from __future__ import annotations

import pytest

from moirs_gym.bullet import capture_c_output


@pytest.fixture(scope="module")
def bullet():
    """A private PyBullet DIRECT client with URDF file caching off (it caches by file name)."""
    with capture_c_output():
        import pybullet as p
        from pybullet_utils.bullet_client import BulletClient

        client = BulletClient(connection_mode=p.DIRECT)
    client.setPhysicsEngineParameter(enableFileCaching=0)
    yield client
    client.disconnect()


@pytest.fixture
def c_output():
    """The context manager that captures what C code prints (PyBullet warnings bypass sys.stdout)."""
    return capture_c_output
