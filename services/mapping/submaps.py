"""The lidar grid as submaps that follow the SLAM pose graph (docs/architecture.md
"Localization (SLAM)"): after a loop closure the map is redrawn from the optimised keyframe
poses, in bounded time.

Every scan belongs to the keyframe the SLAM estimate of its tick hangs from (``slam/pose``'s
``keyframe_index``). The scans of one keyframe go into that keyframe's submap: a window of the
map's own lattice around the keyframe, integrated as :class:`~services.mapping.occupancy.OccupancyGrid`
integrates (the same rays, cells and clamped log-odds), and drawn where the keyframe was when its
first scan came (its reference pose). The map folds the submaps, oldest first, each placed
at its keyframe's current pose, onto one log-odds grid as scans are folded onto a plain one:
``L = clip(L + L_k)`` with the occupancy clamps, so newer evidence changes the mind of older as
it does scan by scan. While no keyframe moves, every submap lies where it was drawn and the map
is updated scan by scan, a window at a time (the live submap folded onto the map of the older
ones). When the graph moves a keyframe by more than ``replace_m`` or ``replace_rad`` (the
``keyframe_poses_xyyaw`` a keyframe tick carries), the map is recomposed: each moved submap is
carried by the rigid motion from its reference pose to the keyframe's new pose (nearest cell,
so a log-odds value is moved, never blended), the others are folded as they are. That costs
one warp per submap of a few hundred cells a side, however long the episode was, where a
rebuild from the scans would cost every scan again (Cartographer's submaps are the same idea:
Hess et al., "Real-Time Loop Closure in 2D LIDAR SLAM", ICRA 2016).

With one submap the map is exactly the :class:`OccupancyGrid` of the same scans; with several
it differs from it only in where the clamps cut (per submap, then per fold). A plain sum of
the submaps was tried first: a wall seen from two keyframes at +3.5 each outvoted a third that
saw through it at -2, and the walls came out about 10 % thicker than the plain grid's (house 2,
offline replay of one episode's scans). Pure: numpy and OpenCV, no bus.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from services.mapping.occupancy import OccupancyGrid, OccupancyParams
from shared.grid import GridSpec
from shared.params import Params, param
from shared.se2 import compose, inverse


@dataclass(frozen=True)
class SubmapParams(Params):
    """When a moved keyframe redraws its submap, and how far its scans reach from it."""

    replace_m: float = param(
        0.025, "a keyframe the pose graph moved this far in metres since its submap was placed "
        "redraws the map (half a 5 cm cell)", gt=0, finite=True)
    replace_rad: float = param(
        0.006, "a keyframe the pose graph turned this far in radians since its submap was "
        "placed redraws the map (half a 5 cm cell at the lidar's 3.5 m range)", gt=0,
        finite=True)
    reach_margin_m: float = param(
        1.0, "a submap covers the lidar's range plus this, in metres, around its keyframe: a "
        "keyframe's scans are taken within the SLAM's keyframe_distance_m (0.3 m) of it, and "
        "the rest of a scan beyond the window is not mapped", gt=0, finite=True)


@dataclass
class Submap:
    """One keyframe's scans: ``logodds`` float32 and ``observed`` bool ``(h, w)`` on the map's
    cells ``[r0:r0+h, c0:c0+w]``, drawn with the keyframe at ``reference_xyyaw`` and now
    placed with it at ``placed_xyyaw`` (both ``(3,)`` float64, map frame)."""

    key: int
    r0: int
    c0: int
    logodds: np.ndarray
    observed: np.ndarray
    reference_xyyaw: np.ndarray
    placed_xyyaw: np.ndarray

    @property
    def moved(self) -> bool:
        return not np.array_equal(self.reference_xyyaw, self.placed_xyyaw)


class SubmapGrid(OccupancyGrid):
    """An :class:`OccupancyGrid` whose scans go into keyframe submaps (module docstring): feed
    it with :meth:`add_scan` and :meth:`place`; its exports are the composite map's."""

    def __init__(self, spec: GridSpec, params: OccupancyParams | None = None,
                 submaps: SubmapParams | None = None) -> None:
        self.submap_params = submaps or SubmapParams()
        super().__init__(spec, params)

    def reset(self, spec: GridSpec | None = None) -> None:
        super().reset(spec)
        self.submaps: list[Submap] = []
        self._live: Submap | None = None
        # The map of the submaps before the live one, which the live one folds onto.
        self._older = np.zeros(self.spec.shape, dtype=np.float32)
        # A map seeded from a published one (a restarted mapping without a log to rebuild
        # from): drawn under the submaps and never moved.
        self._base: tuple[np.ndarray, np.ndarray] | None = None
        self.recompositions = 0
        self.last_recompose_ms = 0.0

    def seed_from_ros(self, values: np.ndarray) -> int:
        known = super().seed_from_ros(values)
        self._base = (self.logodds.copy(), self.observed.copy())
        return known

    def add_scan(self, pose_xyyaw: np.ndarray, ranges: np.ndarray, angle_min_rad: float,
                 angle_increment_rad: float, range_min_m: float, range_max_m: float,
                 keyframe_index: int, keyframe_xyyaw: np.ndarray) -> int:
        """One scan (arguments as :meth:`OccupancyGrid.update`; ``pose_xyyaw`` the SLAM
        estimate) of the tick whose estimate hangs from keyframe ``keyframe_index``, now at
        ``keyframe_xyyaw`` ``(3,)``; returns the cells touched."""
        key_pose = np.asarray(keyframe_xyyaw, dtype=np.float64)
        if key_pose.shape != (3,) or not np.all(np.isfinite(key_pose)):
            raise ValueError(f"keyframe_xyyaw must be 3 finite numbers, got {keyframe_xyyaw!r}")
        live = self._live
        key = int(keyframe_index)
        if live is None or live.key != key:
            live = self._open(key, key_pose, range_max_m)
        if key < 0:
            # No keyframe (the estimate dead-reckoned before the first): a submap over the
            # whole map that no graph move carries, the scan where its pose says.
            pose = np.asarray(pose_xyyaw, dtype=np.float64)
        else:
            # The scan in the frame its submap is drawn in: the keyframe at its reference pose.
            pose = compose(live.reference_xyyaw, compose(inverse(key_pose), np.asarray(pose_xyyaw)))
        window = self.scan_delta(pose, ranges, angle_min_rad, angle_increment_rad,
                                 range_min_m, range_max_m)
        self.scans += 1
        self.cells_touched_last = 0
        if window is None:
            return 0
        (r0, r1, c0, c1), delta = window
        h, w = live.logodds.shape
        # The scan's window within the submap's (what lies beyond it is not mapped).
        a0, a1 = max(r0, live.r0), min(r1, live.r0 + h)
        b0, b1 = max(c0, live.c0), min(c1, live.c0 + w)
        if a1 <= a0 or b1 <= b0:
            return 0
        d = delta[a0 - r0:a1 - r0, b0 - c0:b1 - c0]
        cells = live.logodds[a0 - live.r0:a1 - live.r0, b0 - live.c0:b1 - live.c0]
        seen = live.observed[a0 - live.r0:a1 - live.r0, b0 - live.c0:b1 - live.c0]
        p = self.params
        updated = np.clip(cells + d, p.clamp_min_logodds, p.clamp_max_logodds)
        touched = d != 0.0
        newly = touched & ~seen
        cells[...] = updated
        seen |= touched
        # The live submap is the newest and lies where it was drawn (:meth:`place` closes a
        # moved one): its cells go onto the map of the older ones as a scan would.
        out = self.logodds[a0:a1, b0:b1]
        folded = np.clip(self._older[a0:a1, b0:b1] + cells, p.clamp_min_logodds, p.clamp_max_logodds)
        changed = (folded != out) | newly
        out[changed] = folded[changed]
        self.observed[a0:a1, b0:b1] |= newly
        rows, cols = np.divmod(np.flatnonzero(changed), b1 - b0)
        self._refresh(rows + a0, cols + b0)
        self.cells_touched_last = int(np.count_nonzero(touched))
        return self.cells_touched_last

    def integrate(self, pose_xyyaw: np.ndarray, frame, slam=None) -> int:
        """``frame``'s scan into the submap of ``slam``'s keyframe, then the keyframe poses it
        carries placed (:meth:`place`); without ``slam``, as an :class:`OccupancyGrid`'s
        scan would go into a submap of its own (key -1, never moved)."""
        if slam is None:
            key, key_pose, poses, base = -1, np.zeros(3), None, 0
        else:
            key, key_pose = slam.keyframe_index, slam.keyframe_pose_xyyaw
            poses, base = slam.keyframe_poses_xyyaw, slam.keyframe_base
        touched = self.cells_touched_last = 0
        if len(frame.scan_m):  # a frame between the lidar's turns carries none
            touched = self.add_scan(pose_xyyaw, frame.scan_m, frame.scan_angle_min_rad,
                                    frame.scan_angle_increment_rad, frame.scan_range_min_m,
                                    frame.scan_range_max_m, key, key_pose)
        if poses is not None and len(poses):
            self.place(poses, base)
        return touched

    def place(self, keyframe_poses_xyyaw: np.ndarray, first_key: int = 0) -> bool:
        """The pose graph's keyframes ``first_key ..`` now at ``keyframe_poses_xyyaw`` ``(K, 3)``
        float64 (map frame); recomposes the map when one of them moved a submap past the
        tolerances, and says whether it did."""
        poses = np.asarray(keyframe_poses_xyyaw, dtype=np.float64).reshape(-1, 3)
        if not np.all(np.isfinite(poses)):
            raise ValueError("keyframe poses must be finite")
        sp = self.submap_params
        moved = False
        for sub in self.submaps:
            i = sub.key - int(first_key)
            if not 0 <= i < len(poses):
                continue
            d = poses[i] - sub.placed_xyyaw
            turn = abs(math.remainder(float(d[2]), math.tau))
            if math.hypot(d[0], d[1]) > sp.replace_m or turn > sp.replace_rad:
                sub.placed_xyyaw = poses[i].copy()
                moved = True
                if sub is self._live:
                    self._close_live()  # its next scans start a submap drawn where it is now
        if moved:
            self._recompose()
        return moved

    def status(self) -> dict:
        """Submaps, recompositions and the last one's wall time."""
        held = sum(sub.logodds.nbytes + sub.observed.nbytes for sub in self.submaps)
        return {"submaps": len(self.submaps), "recompositions": self.recompositions,
                "recompose_ms_last": round(self.last_recompose_ms, 3),
                "submaps_mb": round(held / 2**20, 2)}

    def _close_live(self) -> None:
        """No submap takes scans any more: the live one keeps only the rows and columns it
        observed (a keyframe's walls hide most of its window), or goes when it observed none."""
        sub, self._live = self._live, None
        if sub is None:
            return
        rows, cols = np.flatnonzero(sub.observed.any(axis=1)), np.flatnonzero(sub.observed.any(axis=0))
        if not len(rows):
            self.submaps.remove(sub)
            return
        win = np.s_[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
        sub.logodds, sub.observed = sub.logodds[win].copy(), sub.observed[win].copy()
        sub.r0, sub.c0 = sub.r0 + int(rows[0]), sub.c0 + int(cols[0])

    def _open(self, key: int, key_pose: np.ndarray, range_max_m: float) -> Submap:
        """A new, empty submap for keyframe ``key`` at ``key_pose``, on the map's lattice."""
        self._close_live()
        spec = self.spec
        res = spec.resolution_m
        half = (range_max_m + self.submap_params.reach_margin_m) / res
        cx = (key_pose[0] - spec.origin_xy_m[0]) / res
        cy = (key_pose[1] - spec.origin_xy_m[1]) / res
        c0, r0 = max(math.floor(cx - half), 0), max(math.floor(cy - half), 0)
        c1, r1 = min(math.ceil(cx + half), spec.cols), min(math.ceil(cy + half), spec.rows)
        if key < 0:  # no keyframe: the whole map, never moved (add_scan)
            c0, r0, c1, r1 = 0, 0, spec.cols, spec.rows
        shape = (max(r1 - r0, 0), max(c1 - c0, 0))
        sub = Submap(key, r0, c0, np.zeros(shape, np.float32), np.zeros(shape, bool),
                     key_pose.copy(), key_pose.copy())
        self.submaps.append(sub)
        self._live = sub
        self._older[...] = self.logodds
        return sub

    def _recompose(self) -> None:
        """The map from every submap at its placement, folded oldest first (module
        docstring)."""
        t0 = time.perf_counter()
        p = self.params
        if self._base is None:
            self.logodds[...] = 0.0
            self.observed[...] = False
        else:
            self.logodds[...], self.observed[...] = self._base
        for sub in self.submaps:
            if sub is self._live:
                self._older[...] = self.logodds
            if not sub.observed.any():
                continue
            if not sub.moved:
                h, w = sub.logodds.shape
                win = np.s_[sub.r0:sub.r0 + h, sub.c0:sub.c0 + w]
                lo, seen = sub.logodds, sub.observed
            else:
                warped = self._warp(sub)
                if warped is None:
                    continue
                (r0, r1, c0, c1), lo, seen8 = warped
                win, seen = np.s_[r0:r1, c0:c1], seen8.view(bool)
            cells = self.logodds[win]
            np.clip(cells + lo, p.clamp_min_logodds, p.clamp_max_logodds, out=cells)
            self.observed[win] |= seen
        self._refresh()
        self.recompositions += 1
        self.last_recompose_ms = 1e3 * (time.perf_counter() - t0)

    def _warp(self, sub: Submap) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray] | None:
        """``sub`` carried by the motion from its reference pose to its placement: the window
        of the map it lands on ``(r0, r1, c0, c1)``, its log-odds float32 and observed uint8
        there (nearest cell); None when it lands off the map."""
        spec = self.spec
        res = spec.resolution_m
        motion = compose(sub.placed_xyyaw, inverse(sub.reference_xyyaw))  # map -> map
        c, s = math.cos(motion[2]), math.sin(motion[2])
        rot = np.array([[c, -s], [s, c]])
        # Cell coordinates (col, row) with cell centres on the integers: world = o + res (u + 0.5).
        o = np.asarray(spec.origin_xy_m, dtype=np.float64)
        shift = (rot @ (o + 0.5 * res) + motion[:2] - o) / res - 0.5  # u' = rot u + shift
        h, w = sub.logodds.shape
        corners = np.array([[sub.c0 - 0.5, sub.r0 - 0.5], [sub.c0 + w - 0.5, sub.r0 - 0.5],
                            [sub.c0 - 0.5, sub.r0 + h - 0.5], [sub.c0 + w - 0.5, sub.r0 + h - 0.5]])
        landed = corners @ rot.T + shift
        c0 = max(math.floor(landed[:, 0].min()), 0)
        c1 = min(math.ceil(landed[:, 0].max()) + 1, spec.cols)
        r0 = max(math.floor(landed[:, 1].min()), 0)
        r1 = min(math.ceil(landed[:, 1].max()) + 1, spec.rows)
        if c1 <= c0 or r1 <= r0:
            return None
        # Destination cell (x, y) of the window -> source cell of the submap: the inverse motion.
        inv_rot = rot.T
        inv_shift = -inv_rot @ shift
        m = np.zeros((2, 3))
        m[:, :2] = inv_rot
        m[:, 2] = inv_rot @ np.array([c0, r0], dtype=np.float64) + inv_shift - [sub.c0, sub.r0]
        size = (c1 - c0, r1 - r0)
        flags = cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP
        lo = cv2.warpAffine(sub.logodds, m, size, flags=flags, borderMode=cv2.BORDER_CONSTANT,
                            borderValue=0.0)
        seen = cv2.warpAffine(sub.observed.view(np.uint8), m, size, flags=flags,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return (r0, r1, c0, c1), lo, seen
