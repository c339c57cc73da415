"""The doorway detector's training and evaluation: metrics, targets, augmentation, the label
rule on real renders, the shipped weights on held-out layouts, the training
loop's calibration and epochs, the data splits."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from services.perception.detector.model import Detector, DoorwayNet, ModelParams, cell_centres_px
from sim_bridge.layouts.model import Box, Doorway, Layout, Wall
from sim_bridge.sensors import CameraParams, apply_depth_noise, intrinsics
from training.detector import labels as lb
from training.detector.atlas import build_atlas
from training.detector.augment import AugmentParams, augment
from training.detector.dataset import DataParams, family_layout, layout_seed
from training.detector.metrics import FP, IGNORED, TP, DetectionTally, match_frame
from training.detector.poses import PoseParams, sample_poses
from training.detector.targets import TargetParams, build_targets

# ---------------------------------------------------------------- metrics


def test_matching_with_ignore_regions_and_all_point_ap() -> None:
    gt = np.array([[0, 0, 10, 10], [20, 0, 30, 10], [40, 0, 50, 10], [60, 0, 70, 10]], float)
    difficult = np.array([False, False, False, True])
    dets = np.array(
        [[0, 0, 10, 10], [0, 1, 10, 11], [100, 0, 110, 10], [20, 0, 30, 10], [60, 0, 70, 10],
         [61, 1, 66, 9], [55, 0, 75, 10]],
        float,
    )
    scores = np.array([0.9, 0.85, 0.8, 0.7, 0.95, 0.6, 0.5])
    # The duplicate of gt 0 is a false positive. On the difficult box: a match is ignored, and
    # so is a detection inside it (IoU 40/100, but all its area inside); one that spills out
    # (IoU 100/200, inside 100/200) is ignored by IoU.
    out = match_frame(dets, scores, gt, difficult)
    assert out.tolist() == [TP, FP, FP, TP, IGNORED, IGNORED, IGNORED]
    wide = np.array([[50, 0, 80, 10]], float)  # IoU 1/3, inside 1/3: a false positive
    assert match_frame(wide, [0.5], gt, difficult).tolist() == [FP]
    dets, scores = dets[:5], scores[:5]
    t = DetectionTally()
    t.add(dets, scores, gt, difficult)
    # Counted by score: TP, FP, FP, TP over 3 labelled doorways: precision 1, 1/2, 1/3, 1/2 at
    # recall 1/3, 1/3, 1/3, 2/3; the envelope gives AP = 1/3 * 1 + 1/3 * 1/2.
    assert t.ap() == pytest.approx(1 / 3 + 1 / 6)
    at = t.at(0.75)
    assert (at["tp"], at["fp"], at["fn"]) == (1, 2, 2)
    assert at["precision"] == pytest.approx(1 / 3) and at["recall"] == pytest.approx(1 / 3)


# ---------------------------------------------------------------- targets, augmentation


def test_targets_peak_at_the_centre_cell_and_weights_sum_to_one() -> None:
    box = np.array([[100.0, 20.0, 180.0, 200.0]], np.float32)
    t = build_targets([box], [np.array([False])], (30, 40))
    ys, xs = cell_centres_px(30, 40)
    r, c = np.unravel_index(int(t.heat[0, 0].argmax()), (30, 40))
    assert t.heat[0, 0, r, c] == 1.0
    assert abs(xs[0, c] - 140.0) <= 4.0 and abs(ys[r, 0] - 110.0) <= 4.0
    assert float(t.box_weight.sum()) == pytest.approx(1.0)
    cells = t.box_weight[0, 0] > 0
    np.testing.assert_array_equal(t.box[0, 0][:, cells].T.unique(dim=0).numpy(), box)
    # A difficult box switches the heatmap loss off around its centre and adds no target.
    td = build_targets([box], [np.array([True])], (30, 40))
    assert float(td.heat.sum()) == 0.0 and float(td.heat_weight[0, 0, r, c]) == 0.0


def test_size_bins_separate_nested_doorways() -> None:
    edges = ModelParams().size_bins_px
    margin = TargetParams().bin_margin
    # An outer doorway and the narrower one seen through it, centred on the same cell.
    outer = [160.0 - 0.75 * edges[-1], 10.0, 160.0 + 0.75 * edges[-1], 200.0]
    inner = [160.0 - 0.3 * edges[0], 30.0, 160.0 + 0.3 * edges[0], 190.0]
    t = build_targets([np.array([outer, inner], np.float32)], [np.zeros(2, bool)], (30, 40), edges)
    peaks = [(int(k), float(t.heat[0, k].max())) for k in range(len(edges) + 1)]
    assert peaks[0][1] == 1.0 and peaks[-1][1] == 1.0  # each a positive in its own bin
    for k, want in ((0, inner), (len(edges), outer)):
        cells = t.box_weight[0, k] > 0
        np.testing.assert_array_equal(t.box[0, k][:, cells].T.unique(dim=0).numpy(), [want])
    # Near a bin edge a box is also a soft (sub-1 peak) target of the neighbouring bin.
    near = np.array([[100.0, 20.0, 100.0 + edges[0] * (1 + 0.5 * (margin - 1)), 200.0]], np.float32)
    t = build_targets([near], [np.zeros(1, bool)], (30, 40), edges)
    assert float(t.heat[0, 1].max()) == 1.0
    assert 0.0 < float(t.heat[0, 0].max()) < 1.0 and float(t.heat[0, 2].max()) == 0.0


def test_augmented_boxes_and_depth_follow_the_pixels() -> None:
    img = np.zeros((1, 240, 320, 3), np.uint8)
    img[0, 40:181, 200:261] = 255  # a white box covering pixel centres 200..260 x 40..180
    depth = np.full((1, 240, 320), 5.0, np.float32)
    depth[0, 40:181, 200:261] = 2.0
    box = np.array([[199.5, 39.5, 260.5, 180.5]], np.float32)
    plain = AugmentParams(
        flip_prob=1.0, zoom_prob=1.0, zoom_max=1.25, brightness=(1, 1), contrast=(1, 1),
        saturation=(1, 1), channel_gain=(1, 1), noise_sigma_max=0.0, depth_noise_scale_max=0.0,
        depth_dropout_prob=0.0,
    )
    for seed in range(3):
        out, dep, boxes, diff = augment(
            torch.from_numpy(img), depth, [box], [np.array([False])],
            np.random.default_rng(seed), plain,
        )
        white = out[0, :, :, 0].numpy() > 127
        rows, cols = np.flatnonzero(white.any(1)), np.flatnonzero(white.any(0))
        seen = np.array([cols[0] - 0.5, rows[0] - 0.5, cols[-1] + 0.5, rows[-1] + 0.5])
        assert len(boxes[0]) == 1 and not diff[0][0]
        np.testing.assert_allclose(boxes[0][0], seen, atol=1.5)
        # Depth moves with the pixels and shrinks by the zoom factor, which the box's
        # growth reveals: the near patch keeps its 2 : 5 ratio to the background.
        zoom = (boxes[0][0, 2] - boxes[0][0, 0]) / (box[0, 2] - box[0, 0])
        d = dep[0].numpy()
        near = d < 3.0 / zoom
        assert np.mean(near == white) > 0.995
        np.testing.assert_allclose(np.median(d[near]), 2.0 / zoom, rtol=0.03)
        np.testing.assert_allclose(np.median(d[~near]), 5.0 / zoom, rtol=0.03)
    # Depth dropout blanks the whole frame.
    drop = AugmentParams(depth_dropout_prob=1.0)
    _, dep, _, _ = augment(
        torch.from_numpy(img), depth, [box], [np.array([False])], np.random.default_rng(0), drop
    )
    assert float(dep.abs().max()) == 0.0


# ---------------------------------------------------------------- the label rule, rendered

WALL_Y_M = 3.0
WALL_T_M = 0.12
DOOR_W_M = 0.9


def _wall_with_doorway(
    name: str, extra: list[Box] | None = None, blind_wall: bool = False
) -> Layout:
    half = 0.5 * DOOR_W_M
    walls = [
        Wall(-3.0, WALL_Y_M, -half, WALL_Y_M, WALL_T_M),
        Wall(half, WALL_Y_M, 3.0, WALL_Y_M, WALL_T_M),
    ]
    if blind_wall:
        walls.append(Wall(-3.0, 1.5, 3.0, 1.5, WALL_T_M))
    door = Doorway(0.0, WALL_Y_M, DOOR_W_M, 0.0, "open", 2.0, WALL_T_M)
    return Layout(
        name,
        walls=walls,
        doorways=[door],
        furniture=extra or [],
        start_poses=[(0.0, 0.0, math.pi / 2)],
    )


HAND_BUILT = [
    _wall_with_doorway("clear"),
    _wall_with_doorway("box in front", [Box(0.0, 1.5, 1.2, 0.3, 1.5)]),
    _wall_with_doorway("wall in front", blind_wall=True),
]
_TEST0 = DataParams().test_seeds[0]
HELD_OUT = [
    ("house", _TEST0),
    ("apartment", _TEST0 + 1),
    ("compact", _TEST0 + 2),
    ("house", _TEST0 + 3),
]
HELD_OUT_FRAMES = 25


@pytest.fixture(scope="module")
def atlas_scene():
    """One scene (one renderer start-up) with the hand-built layouts and the held-out ones."""
    from sim_bridge.scene import Scene

    layouts = HAND_BUILT + [family_layout(f, s) for f, s in HELD_OUT]
    atlas, entries = build_atlas(layouts)
    scene = Scene(atlas, seed=7)
    yield scene, entries
    scene.close()


def _labels(scene, entry, pose):
    x, y, yaw = pose
    f = scene.render(np.array([x + entry.offset_x_m, y, yaw]))
    ids = scene.doorway_actor_ids[
        entry.doorway_start : entry.doorway_start + len(entry.layout.doorways)
    ]
    return f, lb.label_frame(entry.layout.doorways, ids, f.depth_m, f.seg, f.K, f.T_world_cam)


def test_label_of_a_doorway_in_full_view(atlas_scene) -> None:
    scene, entries = atlas_scene
    _, labs = _labels(scene, entries[0], (0.0, 0.0, math.pi / 2))
    (lab,) = labs
    assert lab.status == lb.LABELLED and lab.visible_px == lab.projected_px
    # Hand projection: the opening's near face at y = 3 - t/2, seen from the camera at
    # y = forward_m, z = height_m; pixel centres inside it span the label box.
    cam = CameraParams()
    K = intrinsics(cam.width_px, cam.height_px, cam.hfov_rad)
    d = WALL_Y_M - 0.5 * WALL_T_M - cam.forward_m
    u0 = K[0, 2] - K[0, 0] * 0.5 * DOOR_W_M / d
    u1 = K[0, 2] + K[0, 0] * 0.5 * DOOR_W_M / d
    v1 = K[1, 2] + K[1, 1] * cam.height_m / d
    want = [math.ceil(u0) - 0.5, 0.0, math.floor(u1) + 0.5, math.floor(v1) + 0.5]
    np.testing.assert_allclose(lab.box, want, atol=1.0)


def test_occluded_and_hidden_doorways_are_not_labelled(atlas_scene) -> None:
    scene, entries = atlas_scene
    for entry in entries[1:3]:
        _, (lab,) = _labels(scene, entry, (0.0, 0.0, math.pi / 2))
        assert lab.projected_px > 1000 and lab.visible_px == 0 and lab.status == lb.UNSEEN


def test_doorway_behind_the_camera_is_not_labelled(atlas_scene) -> None:
    scene, entries = atlas_scene
    _, (lab,) = _labels(scene, entries[0], (0.0, 0.0, -math.pi / 2))
    assert lab.status == lb.UNSEEN and lab.projected_px == 0


def test_doorway_partly_out_of_view_is_difficult(atlas_scene) -> None:
    scene, entries = atlas_scene
    # Turned so that the opening's far jamb leaves the image: half in view is not enough.
    cam = CameraParams()
    yaw = math.pi / 2 - 0.5 * cam.hfov_rad
    _, (lab,) = _labels(scene, entries[0], (0.0, 0.0, yaw))
    p = lb.LabelParams()
    assert 0.0 < lab.in_view_width < p.min_in_view_width_fraction
    assert lab.status == lb.DIFFICULT


def test_doorway_seen_edge_on_or_too_close_is_difficult(atlas_scene) -> None:
    scene, entries = atlas_scene
    p = lb.LabelParams()
    face_y = WALL_Y_M - 0.5 * WALL_T_M
    # Beside the opening, close to the wall, looking at its centre: far off its normal.
    x, y = 1.5, face_y - 0.4
    yaw = math.atan2(face_y - y, 0.0 - x)
    _, (lab,) = _labels(scene, entries[0], (x, y, yaw))
    assert lab.view_angle_rad > p.max_view_angle_rad and lab.status == lb.DIFFICULT
    # Within the angle but nearer to the plane than the least distance (camera centre 0.4 m).
    x, y = 0.55, face_y - 0.4
    yaw = math.atan2(face_y - y, 0.0 - x)
    y -= CameraParams().forward_m * math.sin(yaw)
    x -= CameraParams().forward_m * math.cos(yaw)
    _, (lab,) = _labels(scene, entries[0], (x, y, yaw))
    assert lab.view_angle_rad < p.max_view_angle_rad
    assert lab.plane_distance_m < p.min_plane_distance_m and lab.status == lb.DIFFICULT


# ---------------------------------------------------------------- the shipped detector


SHIPPED_RECALL_FLOOR = 0.8  # on held-out layouts, at the shipped confidence threshold


def test_shipped_detector_recall_on_held_out_layouts(atlas_scene) -> None:
    from sim_bridge.layouts import ground_truth as gtm

    scene, entries = atlas_scene
    det = Detector.load()
    tally = DetectionTally()
    aimed = PoseParams(aimed_fraction=1.0)
    for (family, seed), entry in zip(HELD_OUT, entries[len(HAND_BUILT) :], strict=True):
        rng = np.random.default_rng(layout_seed(family, seed, 2))
        poses = sample_poses(entry.layout, gtm.compute(entry.layout), HELD_OUT_FRAMES, rng, aimed)
        for x, y, yaw in poses:
            f, labs = _labels(scene, entry, (x - entry.offset_x_m, y, yaw))
            gt, diff, _ = lb.boxes_of(labs)
            depth = apply_depth_noise(f.depth_m, CameraParams(), rng)
            boxes, scores = det.detect(f.rgb, depth)
            assert np.all(scores >= det.thresholds.confidence)
            tally.add(boxes, scores, gt, diff)
    # Four layouts of the test split: on the first two alone, one doorway more or less moved
    # recall across this floor.
    assert tally.n_gt >= 60
    assert tally.at(det.thresholds.confidence)["recall"] >= SHIPPED_RECALL_FLOOR


def test_calibration_is_fitted_on_the_raw_scores_of_the_same_net(monkeypatch) -> None:
    from services.perception.detector.calibration import IDENTITY
    from training.detector import train as tr

    det = Detector(DoorwayNet().eval(), calibration=(2.0, 1.0))
    seen = []

    def fake_tally(detector, fs):
        seen.append(detector)
        t = DetectionTally()
        t.add(np.array([[0, 0, 10, 10], [50, 0, 60, 10]], float), np.array([0.9, 0.2]),
              np.array([[0, 0, 10, 10]], float), np.array([False]))
        return t, {}

    monkeypatch.setattr(tr, "tally_frames", fake_tally)
    tr.calibrate(det, None)
    # The same (already folded) inference net, not a second folding of it; no calibration.
    assert seen[0].net is det.net and seen[0].calibration == IDENTITY
    assert det.calibration == (2.0, 1.0)


def test_an_epoch_draws_a_repeated_familys_frames_that_many_times() -> None:
    from training.detector.dataset import FrameSet
    from training.detector.train import epoch_index

    layouts = [
        {"family": "house", "frames": 2},
        {"family": "compact", "frames": 3},
        {"family": "house", "frames": 1},
    ]
    n = 6
    fs = FrameSet(
        np.zeros((n, 1, 1, 3), np.uint8), np.zeros((n, 1, 1), np.uint16), np.zeros((n, 3)),
        np.zeros((0, 4)), np.zeros(0, np.int64), np.zeros(0, bool), np.zeros(0, np.int64),
        {"layouts": layouts},
    )
    assert epoch_index(fs, ()).tolist() == [0, 1, 2, 3, 4, 5]
    assert epoch_index(fs, (("house", 3),)).tolist() == [0, 0, 0, 1, 1, 1, 2, 3, 4, 5, 5, 5]
    with pytest.raises(ValueError, match="whole numbers"):
        epoch_index(fs, (("house", 0),))


def test_extra_train_seeds_add_layouts_of_one_family_to_the_train_split_only() -> None:
    from training.detector.dataset import plan

    p = DataParams(
        train_seeds=(0, 3), val_seeds=(3, 4), test_seeds=(4, 5),
        extra_train_seeds=(("house", 7, 9), ("house", 8, 10)),
    )
    assert p.seeds("train", "house") == [0, 1, 2, 7, 8, 9]
    assert p.seeds("train", "compact") == [0, 1, 2]
    assert p.seeds("val", "house") == [3]
    jobs = plan(p, ("house", "compact"), ("train", "test"))
    assert jobs == [("train", "house", s) for s in (0, 1, 2, 7, 8, 9)] + [
        ("train", "compact", s) for s in (0, 1, 2)
    ] + [("test", "house", 4), ("test", "compact", 4)]
    with pytest.raises(ValueError, match="overlap the held-out"):
        DataParams(train_seeds=(0, 3), val_seeds=(3, 4), test_seeds=(4, 5),
                   extra_train_seeds=(("house", 4, 6),))
    with pytest.raises(ValueError, match="empty"):
        DataParams(extra_train_seeds=(("house", 90, 90),))
