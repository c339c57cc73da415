"""The keyframe pose graph: odometry links between consecutive keyframes, loop closures between
distant ones, optimised incrementally with GTSAM's iSAM2.

Kaess et al. 2012, "iSAM2: Incremental smoothing and mapping using the Bayes tree": each new
keyframe and its link re-solve only the part of the graph they touch, so a keyframe costs
about the same however long the episode; a loop closure re-solves the loop it closes, and a few
further updates relinearise it where the correction was large. GTSAM (``gtsam`` on PyPI) is
the maintained library behind it, with planar poses (``Pose2``) and robust noise models. Loop
closures are Gaussian by default, as slam_toolbox's: they are accepted only on a strong match,
and a robust kernel would also blunt a true closure of a large drift; a Cauchy or Huber kernel
(GTSAM's ``noiseModel.Robust``) is a parameter away, and bends the graph far less for one wrong
closure.

Poses are ``(3,)`` float64 ``(x_m, y_m, yaw_rad)`` in the map frame, keyframes numbered from 0
in the order they were added; a link's measurement is the second pose seen from the first
(:func:`shared.se2.between`).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from shared.params import Params, param

# The first keyframe anchors the map frame (the gauge): held at its pose to well below a
# millimetre, which leaves every other pose free.
_ANCHOR_SIGMAS = np.array([1e-4, 1e-4, 1e-4])


@dataclass(frozen=True)
class PoseGraphParams(Params):
    """Noise of the graph's links and the iSAM2 solver's settings."""

    # Standard deviations of a link between consecutive keyframes (their scan-matched
    # relative pose), in the first keyframe's frame, and of a loop closure.
    # The scan-matched link between keyframes 0.3 m apart errs by 2 to 3 mm and about 1 mrad
    # (RMS over the house replays, services.slam.replay); twice that, so that a closure bends
    # the chain where it is weakest rather than all of it.
    odometry_sigma_xy_m: float = param(0.005, "a consecutive link's x and y, metres", gt=0, finite=True)
    odometry_sigma_yaw_rad: float = param(0.003, "a consecutive link's rotation, radians", gt=0,
                                          finite=True)
    loop_sigma_xy_m: float = param(0.03, "a loop closure's x and y, metres", gt=0, finite=True)
    loop_sigma_yaw_rad: float = param(
        0.015, "a loop closure's rotation, radians", gt=0, finite=True)
    loop_kernel: str = param(
        "none", "robust kernel on loop closures: 'none' (Gaussian: a verified closure pulls "
        "with its full weight however far the drift has gone), 'cauchy' or 'huber' (a closure "
        "far off its links weighs less, which also blunts a true closure of a large drift)",
        source="slam_toolbox ceres_loss_function None", choices=("none", "cauchy", "huber"))
    loop_kernel_width: float = param(3.0, "the kernel's width, in standard deviations of a "
                                     "closure's whitened error", source="GTSAM", gt=0)
    relinearize_threshold: float = param(
        0.01, "iSAM2 relinearises a pose whose update exceeds this (metres or radians)",
        source="GTSAM ISAM2Params default 0.1, tightened for loops of a few metres", gt=0)
    closure_updates: int = param(
        3, "further iSAM2 updates after a loop closure (each relinearises and re-solves what "
        "moved)", source="doorway-explorer", integer=True, ge=0)


def _pose2(xyyaw: np.ndarray, name: str) -> gtsam.Pose2:
    v = np.asarray(xyyaw, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be 3 finite numbers (x_m, y_m, yaw_rad), got {xyyaw!r}")
    return gtsam.Pose2(float(v[0]), float(v[1]), float(v[2]))


def _covariance(cov: np.ndarray) -> np.ndarray:
    c = np.asarray(cov, dtype=np.float64)
    if c.shape != (3, 3) or not np.all(np.isfinite(c)) or not np.allclose(c, c.T) or np.linalg.eigvalsh(c)[0] <= 0:
        raise ValueError(f"a loop's covariance must be a finite symmetric positive definite 3 x 3, got {cov!r}")
    return 0.5 * (c + c.T)


class PoseGraph:
    """Keyframe poses, their links and their iSAM2 solution (module docstring)."""

    def __init__(self, params: PoseGraphParams | None = None) -> None:
        self.params = params or PoseGraphParams()
        p = self.params
        isam = gtsam.ISAM2Params()
        isam.setRelinearizeThreshold(p.relinearize_threshold)
        isam.relinearizeSkip = 1
        self._isam = gtsam.ISAM2(isam)
        self._odometry_noise = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([p.odometry_sigma_xy_m, p.odometry_sigma_xy_m, p.odometry_sigma_yaw_rad]))
        self._loop_noise = self._robust(gtsam.noiseModel.Diagonal.Sigmas(
            np.array([p.loop_sigma_xy_m, p.loop_sigma_xy_m, p.loop_sigma_yaw_rad])))
        self._anchor_noise = gtsam.noiseModel.Diagonal.Sigmas(_ANCHOR_SIGMAS)
        self._count = 0
        self._loops: list[tuple[int, int]] = []
        self._poses = np.zeros((0, 3))

    def __len__(self) -> int:
        return self._count

    def _robust(self, noise):
        """``noise`` under the loop closures' ``loop_kernel`` (itself for ``none``)."""
        p = self.params
        if p.loop_kernel == "none":
            return noise
        kernel = {"cauchy": gtsam.noiseModel.mEstimator.Cauchy,
                  "huber": gtsam.noiseModel.mEstimator.Huber}[p.loop_kernel]
        return gtsam.noiseModel.Robust.Create(kernel.Create(p.loop_kernel_width), noise)

    @property
    def loops(self) -> list[tuple[int, int]]:
        """The ``(i, j)`` keyframe pairs of the loop closures added, in order."""
        return list(self._loops)

    def add_keyframe(self, initial_xyyaw: np.ndarray, odometry_xyyaw: np.ndarray | None = None) -> int:
        """Add the next keyframe at ``initial_xyyaw`` ``(3,)``, linked to the previous one by
        ``odometry_xyyaw`` ``(3,)`` (this keyframe seen from the previous; required for every
        keyframe but the first, which anchors the map frame). Solves incrementally; returns
        the keyframe's number."""
        key = self._count
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        values.insert(key, _pose2(initial_xyyaw, "initial_xyyaw"))
        if key == 0:
            if odometry_xyyaw is not None:
                raise ValueError("the first keyframe has no previous one to link odometry_xyyaw to")
            graph.add(gtsam.PriorFactorPose2(key, _pose2(initial_xyyaw, "initial_xyyaw"), self._anchor_noise))
        else:
            if odometry_xyyaw is None:
                raise ValueError(f"keyframe {key} needs odometry_xyyaw from keyframe {key - 1}")
            graph.add(gtsam.BetweenFactorPose2(key - 1, key, _pose2(odometry_xyyaw, "odometry_xyyaw"),
                                               self._odometry_noise))
        self._isam.update(graph, values)
        self._count += 1
        self._read_back()
        return key

    def add_loop(self, i: int, j: int, relative_xyyaw: np.ndarray, covariance: np.ndarray | None = None) -> None:
        """Close a loop: keyframe ``j`` measured from keyframe ``i`` at ``relative_xyyaw``
        ``(3,)``, with noise ``covariance`` ``(3, 3)`` (m^2, rad^2, in keyframe ``j``'s frame,
        as GTSAM's ``BetweenFactorPose2`` measures its error; None: the ``loop_sigma_*``
        params'), under ``loop_kernel``; then re-solve (``closure_updates`` further iSAM2
        updates) and refresh every pose."""
        if not (0 <= i < self._count and 0 <= j < self._count and i != j):
            raise ValueError(f"a loop needs two different keyframes of 0..{self._count - 1}, got {i}, {j}")
        noise = self._loop_noise if covariance is None else self._robust(
            gtsam.noiseModel.Gaussian.Covariance(_covariance(covariance)))
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.BetweenFactorPose2(i, j, _pose2(relative_xyyaw, "relative_xyyaw"), noise))
        self._isam.update(graph, gtsam.Values())
        for _ in range(self.params.closure_updates):
            self._isam.update()
        self._loops.append((int(i), int(j)))
        self._read_back()

    def _read_back(self) -> None:
        # Every pose, not the newest alone: after a closure, later updates keep relinearising
        # (and moving) poses of the loop.
        self._poses = gtsam.utilities.extractPose2(self._isam.calculateEstimate()).reshape(-1, 3)

    def poses(self) -> np.ndarray:
        """``(K, 3)`` float64 current estimate of every keyframe pose, in keyframe order."""
        return self._poses.copy()

    def pose(self, key: int) -> np.ndarray:
        """``(3,)`` float64 current estimate of keyframe ``key``."""
        if not 0 <= key < self._count:
            raise ValueError(f"no keyframe {key}; there are {self._count}")
        return self._poses[key].copy()

