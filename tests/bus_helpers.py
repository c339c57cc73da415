"""Helpers the tests import by name (``from bus_helpers import Collector``).

They live outside ``conftest.py``: pytest imports every folder's ``conftest.py`` as the module
``conftest``, so ``from conftest import ...`` found whichever one was collected last.
"""

from __future__ import annotations

import numpy as np

from shared.run_params import RunParams

# The run section of a stage tested on its own, with no SLAM service beside it: it takes each
# frame's odometry pose (run.pose_source's default is slam, which a stage would wait for).
ODOMETRY_RUN = RunParams(pose_source="odometry")


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago, outside the kernel's ephemeral
    range and reserved as a stack's router port is (shared/ports.py): no service's own
    listener or outgoing connection takes it before the test's router binds it."""
    from shared.ports import reserve_free_port

    return reserve_free_port()


class Collector:
    """Decoded messages of one topic, in arrival order."""

    def __init__(self, session, key: str, msg_type):
        import threading

        from shared.schema import decode

        self.items = []
        self._cond = threading.Condition()

        def on_sample(sample):
            with self._cond:
                self.items.append(decode(sample.payload.to_bytes(), msg_type))
                self._cond.notify_all()

        self.sub = session.declare_subscriber(key, on_sample)

    def wait(self, n: int, timeout: float = 10.0):
        with self._cond:
            assert self._cond.wait_for(lambda: len(self.items) >= n, timeout), (
                f"got {len(self.items)} of {n} messages")
        return self.items

    def close(self):
        self.sub.undeclare()


def rect_room_scan(pose, bounds, beams=360, angle_min=-np.pi, range_max=3.5):
    """Exact lidar ranges float32 ``(beams,)`` from ``pose`` (x, y, yaw) to the walls of the
    rectangle ``bounds`` (x0, y0, x1, y1); beams at or past ``range_max`` read +inf."""
    x0, y0, x1, y1 = bounds
    x, y, yaw = pose
    a = yaw + angle_min + (2 * np.pi / beams) * np.arange(beams)
    c, s = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (x1 - x) / c, np.where(c < 0, (x0 - x) / c, np.inf))
        ty = np.where(s > 0, (y1 - y) / s, np.where(s < 0, (y0 - y) / s, np.inf))
    r = np.minimum(tx, ty)
    return np.where(r >= range_max, np.inf, r).astype(np.float32)
