"""Rendered doorway data: frames of many layouts with simulator labels, split by layout seed.

Sources: the procedural families (``house``, ``apartment``, ``compact``), each seed one layout,
and the TurtleBot3 house imported from its SDF. Splits go by layout, never by frame:
``train``, ``val`` and ``test`` take the seed ranges of :class:`DataParams` in every family; the
TurtleBot3 house forms its own held-out split ``tb3`` (no training frame comes from it).

Each layout is rendered under seeded lightings, from poses of
:mod:`~training.detector.poses`, and stored as one compressed ``.npz``:
``rgb`` (N, H, W, 3) uint8, ``depth_mm`` (N, H, W) uint16 noise-free depth along the optical axis
in millimetres (0 invalid; the renderer's own resolution is a millimetre),
``poses`` (N, 3) float32 (x_m, y_m, yaw_rad), and the boxes of all
frames flattened: ``boxes`` (M, 4) float32 xyxy pixels, ``box_frame`` (M,) int32 frame index,
``box_difficult`` (M,) bool, ``box_doorway`` (M,) int32 doorway index, plus ``meta`` (JSON).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.config import REPO_ROOT
from shared.params import param
from sim_bridge.layouts.model import Layout
from training.detector.atlas import build_atlas
from training.detector.labels import LabelParams, boxes_of, label_frame, pixel_rays
from training.detector.poses import PoseParams, sample_poses

log = logging.getLogger(__name__)

DATA_DIR = REPO_ROOT / "data" / "doorways"
TB3_SDF = REPO_ROOT.parent / "shared" / "layouts" / "turtlebot3_house" / "model.sdf"
FAMILY_SPLITS = ("train", "val", "test")
SPLITS = (*FAMILY_SPLITS, "tb3")
TB3 = "tb3"


@dataclass(frozen=True)
class DataParams:
    """What ``make-data`` renders."""

    train_seeds: tuple[int, int] = param((0, 60), "layout seeds [first, last) of the train split")
    val_seeds: tuple[int, int] = param(
        (60, 70), "layout seeds [first, last) of the validation split"
    )
    test_seeds: tuple[int, int] = param((70, 80), "layout seeds [first, last) of the test split")
    extra_train_seeds: tuple[tuple[str, int, int], ...] = param(
        (("house", 80, 200),),
        "more train layouts of one family, (family, first, last): seeds past the held-out "
        "ranges (the house family, most doorways seen from afar and at angles, needs the most)",
    )
    house_frames: int = param(64, "frames per house layout (doorway-rich, so the most)")
    apartment_frames: int = param(40, "frames per apartment layout")
    compact_frames: int = param(32, "frames per compact layout")
    tb3_frames: int = param(240, "frames of the TurtleBot3 house (split tb3)")
    lightings: int = param(2, "seeded lightings (scenes) per atlas of the train and val splits")
    atlas_splits: tuple[str, ...] = param(
        ("train", "val"),
        "splits rendered in atlases of many layouts; the others get one scene "
        "per layout and lighting, exactly as the simulator renders them",
    )
    atlas_layouts: int = param(
        5,
        "most layouts per atlas: each gets point lights of its own, and SAPIEN's shaders "
        "take few point lights per scene",
    )
    held_out_lightings: int = param(1, "lightings per layout of the splits not rendered in atlases")
    tb3_lightings: int = param(3, "lightings of the TurtleBot3 house")

    def __post_init__(self) -> None:
        held_out = [range(*self.val_seeds), range(*self.test_seeds)]
        for family, lo, hi in self.extra_train_seeds:
            if hi <= lo or any(lo < r.stop and r.start < hi for r in held_out):
                raise ValueError(
                    f"extra train seeds {family} {lo}-{hi} are empty or overlap the held-out "
                    f"seeds {self.val_seeds}, {self.test_seeds}"
                )

    def seeds(self, split: str, family: str | None = None) -> list[int]:
        """Layout seeds of ``split``; for ``train`` and a ``family``, its extra seeds too."""
        if split not in FAMILY_SPLITS:
            raise ValueError(
                f"split {split!r} has no seed range; family splits are {FAMILY_SPLITS}"
            )
        out = list(range(*getattr(self, f"{split}_seeds")))
        if split == "train":
            for fam, lo, hi in self.extra_train_seeds:
                if fam == family:
                    out += [s for s in range(lo, hi) if s not in out]
        return out

    def frames(self, family: str) -> int:
        if family == TB3:
            return self.tb3_frames
        return getattr(self, f"{family}_frames")


@dataclass
class FrameSet:
    """Frames with their labels (module docstring for the fields)."""

    rgb: np.ndarray
    depth_mm: np.ndarray
    poses: np.ndarray
    boxes: np.ndarray
    box_frame: np.ndarray
    box_difficult: np.ndarray
    box_doorway: np.ndarray
    meta: dict

    def __len__(self) -> int:
        return len(self.rgb)

    def frame_boxes(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """``(boxes (K, 4) float32, difficult (K,) bool)`` of frame ``i``."""
        m = self.box_frame == i
        return self.boxes[m], self.box_difficult[m]

    def frame_labels(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """:meth:`frame_boxes` of every frame at once: lists of ``boxes`` (K, 4) and
        ``difficult`` (K,)."""
        order = np.argsort(self.box_frame, kind="stable")
        cuts = np.searchsorted(self.box_frame[order], np.arange(len(self) + 1))
        boxes = [self.boxes[order[cuts[i] : cuts[i + 1]]] for i in range(len(self))]
        diff = [self.box_difficult[order[cuts[i] : cuts[i + 1]]] for i in range(len(self))]
        return boxes, diff

    def depth_m(self, index) -> np.ndarray:
        """Depth of frames ``index`` in metres, float32 (0 invalid)."""
        return self.depth_mm[index].astype(np.float32) * np.float32(1e-3)

    @property
    def n_labelled(self) -> int:
        return int((~self.box_difficult).sum())


def layout_seed(family: str, seed: int, k: int) -> int:
    tag = {"house": 1, "apartment": 2, "compact": 3, TB3: 4}.get(family, 9)
    return int(np.random.SeedSequence([tag, int(seed), int(k)]).generate_state(1)[0])


def family_layout(family: str, seed: int) -> Layout:
    """Layout ``seed`` of a procedural family, or the TurtleBot3 house for ``family == "tb3"``."""
    if family == TB3:
        return file_layout(TB3_SDF)
    from sim_bridge.layouts.families import generate

    return generate(family, int(seed))


def file_layout(path: str | Path) -> Layout:
    """A layout from a file: layout JSON, Gazebo SDF or map_server YAML (the layout CLI's rule)."""
    from sim_bridge.layouts.cli import load_layout_arg

    return load_layout_arg(path=path)


def render_layouts(
    layouts: list[Layout],
    n_frames: list[int],
    seeds: list[int],
    lightings: int = 1,
    atlas: bool = True,
    pose_params: PoseParams | None = None,
    label_params: LabelParams | None = None,
    scene_seed: int = 0,
) -> list[FrameSet]:
    """Render ``n_frames[i]`` labelled frames of each ``layouts[i]``, one frame set each.

    Poses of layout ``i`` come from ``seeds[i]`` alone; its frames are split evenly over
    ``lightings`` seeded scenes (seeds from ``scene_seed``). With ``atlas`` all layouts share
    each scene (:mod:`~training.detector.atlas`: one renderer start-up instead of one
    per layout); without, each layout gets scenes of its own, exactly as the simulator builds
    them. Stored poses are in each layout's own coordinates.
    """
    from sim_bridge.layouts import ground_truth as gtm

    if not (len(layouts) == len(n_frames) == len(seeds)):
        raise ValueError(
            f"{len(layouts)} layouts, {len(n_frames)} frame counts, {len(seeds)} seeds"
        )
    if lightings < 1 or any(n < 1 for n in n_frames):
        raise ValueError(
            f"need lightings >= 1 and every frame count >= 1, got {lightings}, {n_frames}"
        )
    label_params = LabelParams() if label_params is None else label_params
    # Groups of (scene layout, [(layout index, atlas entry)]): one group, or one per layout.
    if atlas:
        big, entries = build_atlas(layouts)
        groups = [(big, list(enumerate(entries)))]
    else:
        groups = []
        for i, lay in enumerate(layouts):
            one, entries = build_atlas([lay])
            groups.append((entries[0].layout, [(i, entries[0])]))
    poses: list[np.ndarray] = [np.zeros((0, 3))] * len(layouts)
    offsets = np.zeros(len(layouts))
    for _, members in groups:
        for i, e in members:
            rng = np.random.default_rng(
                int(np.random.SeedSequence([int(seeds[i]), 0]).generate_state(1)[0])
            )
            poses[i] = sample_poses(e.layout, gtm.compute(e.layout), n_frames[i], rng, pose_params)
            offsets[i] = e.offset_x_m
    frames: list[list] = [[] for _ in layouts]
    for g, (scene_layout, members) in enumerate(groups):
        for k in range(lightings):
            sseed = int(np.random.SeedSequence([int(scene_seed), g, k]).generate_state(1)[0])
            for i, f_i, frame, labs in _render_group(
                scene_layout, members, poses, lightings, k, sseed, label_params, atlas
            ):
                frames[i].append((f_i, frame.rgb, depth_to_mm(frame.depth_m), boxes_of(labs)))
    sets = []
    for i, lay in enumerate(layouts):
        rows = frames[i]
        order = np.array([r[0] for r in rows], np.int64)
        p = poses[i][order].copy()
        p[:, 0] -= offsets[i]
        lab = [r[3] for r in rows]
        sets.append(
            FrameSet(
                rgb=np.stack([r[1] for r in rows]),
                depth_mm=np.stack([r[2] for r in rows]),
                poses=p.astype(np.float32),
                boxes=np.concatenate([b for b, _, _ in lab]).astype(np.float32).reshape(-1, 4),
                box_frame=np.concatenate(
                    [np.full(len(b), j, np.int32) for j, (b, _, _) in enumerate(lab)]
                ),
                box_difficult=np.concatenate([d for _, d, _ in lab]).astype(bool),
                box_doorway=np.concatenate([n for _, _, n in lab]).astype(np.int32),
                meta={
                    "layout": lay.name,
                    "family": lay.family,
                    "seed": int(lay.seed),
                    "pose_seed": int(seeds[i]),
                    "lightings": int(lightings),
                    "atlas": bool(atlas),
                    "doorways": len(lay.doorways),
                },
            )
        )
    return sets


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """``(H, W)`` float metres -> uint16 millimetres (0 stays 0, the top of the range clips)."""
    return np.clip(np.rint(np.asarray(depth_m) * 1e3), 0, np.iinfo(np.uint16).max).astype(np.uint16)


def _render_group(scene_layout, members, poses, lightings, k, scene_seed, label_params, atlas):
    """Yield ``(layout index, pose index, frame, labels)`` for lighting ``k`` of one scene; an
    atlas lights each member layout with point lights of its own."""
    from sim_bridge.scene import Scene

    rays = None
    regions = [e.layout.bounds_m() for _, e in members] if atlas else None
    with Scene(scene_layout, seed=scene_seed, light_regions=regions) as scene:
        for i, e in members:
            ids = scene.doorway_actor_ids[
                e.doorway_start : e.doorway_start + len(e.layout.doorways)
            ]
            for f_i in np.array_split(np.arange(len(poses[i])), lightings)[k]:
                f = scene.render(poses[i][f_i])
                if rays is None:
                    rays = pixel_rays(f.K, f.rgb.shape[1], f.rgb.shape[0])
                labs = label_frame(
                    e.layout.doorways, ids, f.depth_m, f.seg, f.K, f.T_world_cam, label_params, rays
                )
                yield i, int(f_i), f, labs


def save_frameset(path: str | Path, fs: FrameSet) -> None:
    """Write ``fs`` as one compressed ``.npz`` (atomically: a partial file never remains)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(
        tmp,
        rgb=fs.rgb,
        depth_mm=fs.depth_mm,
        poses=fs.poses,
        boxes=fs.boxes,
        box_frame=fs.box_frame,
        box_difficult=fs.box_difficult,
        box_doorway=fs.box_doorway,
        meta=np.array(json.dumps(fs.meta)),
    )
    tmp.replace(path)


def load_frameset(path: str | Path) -> FrameSet:
    with np.load(path) as z:
        return FrameSet(
            rgb=z["rgb"],
            depth_mm=z["depth_mm"],
            poses=z["poses"],
            boxes=z["boxes"],
            box_frame=z["box_frame"],
            box_difficult=z["box_difficult"],
            box_doorway=z["box_doorway"],
            meta=json.loads(str(z["meta"])),
        )


def concat(sets: list[FrameSet]) -> FrameSet:
    """One frame set of several; box frame indices are renumbered."""
    if not sets:
        raise ValueError("no frame sets to concatenate")
    offsets = np.cumsum([0] + [len(s) for s in sets[:-1]])
    return FrameSet(
        rgb=np.concatenate([s.rgb for s in sets]),
        depth_mm=np.concatenate([s.depth_mm for s in sets]),
        poses=np.concatenate([s.poses for s in sets]),
        boxes=np.concatenate([s.boxes for s in sets]),
        box_frame=np.concatenate(
            [s.box_frame + o for s, o in zip(sets, offsets, strict=True)]
        ).astype(np.int32),
        box_difficult=np.concatenate([s.box_difficult for s in sets]),
        box_doorway=np.concatenate([s.box_doorway for s in sets]),
        meta={"layouts": [{**s.meta, "frames": len(s)} for s in sets]},
    )


def plan(
    params: DataParams, families: tuple[str, ...], splits: tuple[str, ...] = SPLITS
) -> list[tuple[str, str, int]]:
    """``(split, family, seed)`` of every layout ``make-data`` renders."""
    jobs = []
    for split in splits:
        if split == TB3:
            jobs.append((TB3, TB3, 0))
            continue
        for family in families:
            jobs += [(split, family, s) for s in params.seeds(split, family)]
    return jobs


def layout_file(root: Path, split: str, family: str, seed: int) -> Path:
    return Path(root) / split / f"{family}_{seed:03d}.npz"


def make_data(
    root: str | Path = DATA_DIR,
    params: DataParams | None = None,
    families: tuple[str, ...] | None = None,
    splits: tuple[str, ...] = SPLITS,
    progress: Callable[[Iterator], Iterator] | None = None,
) -> dict:
    """Render every planned layout not yet on disk (so an interrupted run resumes).

    Returns :func:`summary` over the planned layouts present afterwards.
    """
    from sim_bridge.layouts.families import FAMILIES

    params = DataParams() if params is None else params
    families = FAMILIES if families is None else tuple(families)
    root = Path(root)
    jobs = plan(params, families, splits)
    todo = [j for j in jobs if not layout_file(root, *j).exists()]
    batches: list[list[tuple[str, str, int]]] = []
    for split in splits:
        mine = [j for j in todo if j[0] == split]
        size = params.atlas_layouts if split in params.atlas_splits else 1
        batches += [mine[k : k + size] for k in range(0, len(mine), size)]
    it = progress(iter(batches)) if progress is not None else iter(batches)
    for batch in it:
        split = batch[0][0]
        layouts = [family_layout(family, seed) for _, family, seed in batch]
        if split == TB3:
            lightings = params.tb3_lightings
        elif split in params.atlas_splits:
            lightings = params.lightings
        else:
            lightings = params.held_out_lightings
        sets = render_layouts(
            layouts,
            [params.frames(f) for _, f, _ in batch],
            [layout_seed(f, s, 0) for _, f, s in batch],
            lightings=lightings,
            atlas=split in params.atlas_splits,
            scene_seed=layout_seed(batch[0][1], batch[0][2], 1),
        )
        for (split_, family, seed), fs in zip(batch, sets, strict=True):
            fs.meta["split"] = split_
            save_frameset(layout_file(root, split_, family, seed), fs)
            log.info("%s %s %d: %d frames, %d boxes", split_, family, seed, len(fs), len(fs.boxes))
    return summary(root, jobs)


def summary(root: Path, jobs: list[tuple[str, str, int]]) -> dict:
    out: dict[str, dict] = {}
    for split, family, seed in jobs:
        path = layout_file(root, split, family, seed)
        if not path.exists():
            continue
        with np.load(path) as z:
            n, diff = len(z["poses"]), z["box_difficult"]
        s = out.setdefault(
            split, {"layouts": 0, "frames": 0, "boxes": 0, "difficult": 0, "bytes": 0}
        )
        s["layouts"] += 1
        s["frames"] += int(n)
        s["boxes"] += int((~diff).sum())
        s["difficult"] += int(diff.sum())
        s["bytes"] += path.stat().st_size
    return out


def load_split(root: str | Path, split: str, families: tuple[str, ...] | None = None) -> FrameSet:
    """Every stored layout of ``split`` (optionally only ``families``), as one frame set."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; splits are {SPLITS}")
    files = sorted((Path(root) / split).glob("*.npz"))
    files = [f for f in files if not f.name.endswith(".tmp.npz")]
    if families is not None:
        files = [f for f in files if f.name.rsplit("_", 1)[0] in families]
    if not files:
        raise FileNotFoundError(
            f"no rendered layouts in {Path(root) / split}: run `doorway detector make-data`"
        )
    return concat([load_frameset(f) for f in files])
