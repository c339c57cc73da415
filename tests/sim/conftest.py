"""Scenes shared by the simulator tests: building one costs far more than using it."""

from __future__ import annotations

import pytest
from sim_rooms import door_room, square_room

from sim_bridge.scene import Scene


@pytest.fixture(scope="module")
def square_scene():
    scene = Scene(square_room(), seed=0)
    yield scene
    scene.close()


@pytest.fixture(scope="module")
def door_scene():
    scene = Scene(door_room(), seed=0)
    yield scene
    scene.close()
