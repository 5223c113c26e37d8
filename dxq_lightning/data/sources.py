"""Frame sources by name: one place that turns a config block into a reader.

A :class:`SourceConfig` is what a YAML config's ``data.train`` / ``data.val`` /
``data.test`` / ``data.predict`` block holds, for example::

    train:
      kind: kitti_odometry
      root: /data/kitti/odometry
      sequences: ["01", "02", "03"]
      camera: image_2
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from filelock import FileLock

from dxq_lightning.data.errors import DataError
from dxq_lightning.data.frame import Frame
from dxq_lightning.data.sizing import check_pixel_budget

SourceKind = Literal["kitti_odometry", "kitti_object", "kitti_raw", "kitti360", "synthetic", "folder"]

DEFAULT_CAMERA = {
    "kitti_odometry": "image_2",
    "kitti_object": "image_2",
    "kitti_raw": "image_02",
    "kitti360": "image_00",
}


@dataclass
class SourceConfig:
    """Where frames come from.

    Attributes:
        kind: the reader: ``kitti_odometry`` (``root/sequences/XX``), ``kitti_object``
            (``root/<split>``), ``kitti_raw`` (``root/<date>/<date>_drive_<drive>_sync``),
            ``kitti360`` (``root/data_2d_raw/<sequence>``), ``synthetic`` (procedural street
            scenes, no files needed) or ``folder`` (an own rig: ``images/``, ``points/``,
            ``calib.yaml``).
        root: dataset root folder (for ``synthetic``: optional cache folder; the set is
            generated there once in the KITTI object layout and read back from disk).
        sequences: odometry sequence ids, KITTI-360 sequence names or ``kitti_raw`` drives.
        split: ``kitti_object`` split folder (``training``, ``testing`` ...).
        velodyne: ``kitti_object`` scan folder (``velodyne`` or ``velodyne_reduced``).
        camera: camera folder name (default per kind: image_2 / image_02 / image_00).
        date: ``kitti_raw`` recording date, e.g. ``2011_09_26``.
        num_frames: ``synthetic`` number of frames.
        seed: ``synthetic`` scene seed (use different seeds for train / val / test).
        render_size: ``synthetic`` rendered image ``[H, W]`` (default: KITTI's 375 x 1242).
        scan: ``synthetic`` LiDAR coverage, ``full`` (360 degrees) or ``fov`` (camera view only, faster).
        rig_rotation_deg: ``synthetic`` spread of the true camera rotation about the nominal rig,
            degrees per axis (default: the generator's 0.6, KITTI-like; see ``SyntheticScenes``).
        camera_image: ``synthetic`` image kind, ``photo`` (default) or ``depth`` (the camera's own
            depth as a grey image: a diagnostic without the cross-modal gap; see ``SyntheticScenes``).
        rig: ``synthetic`` rig, ``kitti`` (default: one KITTI-like camera and HDL-64E) or ``random``
            (every frame draws its own camera, LiDAR and mount; see ``SyntheticScenes``).
        pixel_budget: ``synthetic`` with ``rig: random``: pixels of every image, each at its
            camera's aspect (default 256 x 832 = 212,992).
        scene_types: ``synthetic`` kinds of scene drawn from uniformly: ``street`` (default),
            ``highway``, ``parking``, ``offroad``, ``suburb``.
        start, stop, step: keep frames ``[start:stop:step]`` of the source (a Python slice).
        repeat: list every frame this many times (ids ``<id>#<k>``), so that a small test set
            is evaluated under several fixed perturbations.
        workers: ``synthetic`` with a ``root``: processes that write the cache the first time
            (the files are the same for any count; 1 writes on the main process).
    """

    kind: SourceKind
    root: str | None = None
    sequences: list[str] = field(default_factory=list)
    split: str = "training"
    velodyne: str = "velodyne"
    camera: str | None = None
    date: str | None = None
    num_frames: int = 64
    seed: int = 0
    render_size: list[int] | None = None
    scan: Literal["full", "fov"] = "fov"
    rig_rotation_deg: float | None = None
    camera_image: Literal["photo", "depth"] | None = None
    rig: Literal["kitti", "random"] | None = None
    pixel_budget: int | None = None
    scene_types: list[str] | None = None
    start: int = 0
    stop: int | None = None
    step: int = 1
    repeat: int = 1
    workers: int = 1


class ConcatFrames:
    """Several frame sources read as one sequence (frame ids stay unique)."""

    def __init__(self, sources: Sequence[Sequence[Frame]]) -> None:
        self.sources = list(sources)
        self.frame_ids = [fid for s in self.sources for fid in _frame_ids(s)]
        self._offsets = []
        total = 0
        for s in self.sources:
            self._offsets.append(total)
            total += len(s)
        self._total = total

    def __len__(self) -> int:
        return self._total

    def __getitem__(self, index: int) -> Frame:
        if not 0 <= index < self._total:
            raise IndexError(f"frame index {index} out of range for {self._total} frames")
        k = bisect.bisect_right(self._offsets, index) - 1
        return self.sources[k][index - self._offsets[k]]


class SubsetFrames:
    """Frames ``[start:stop:step]`` of a source."""

    def __init__(
        self, source: Sequence[Frame], start: int = 0, stop: int | None = None, step: int = 1
    ) -> None:
        if step < 1:
            raise ValueError(f"step must be >= 1, got {step}")
        self.source = source
        self.indices = list(range(len(source)))[start:stop:step]
        ids = _frame_ids(source)
        self.frame_ids = [ids[i] for i in self.indices]

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, index: int) -> Frame:
        return self.source[self.indices[index]]


class RepeatFrames:
    """Every frame of a source ``times`` times in a row, with ids ``<frame_id>#<k>``."""

    def __init__(self, source: Sequence[Frame], times: int) -> None:
        if times < 1:
            raise ValueError(f"repeat must be >= 1, got {times}")
        self.source, self.times = source, times
        self.frame_ids = [f"{fid}#{k}" for fid in _frame_ids(source) for k in range(times)]

    def __len__(self) -> int:
        return len(self.source) * self.times

    def __getitem__(self, index: int) -> Frame:
        if not 0 <= index < len(self):
            raise IndexError(f"frame index {index} out of range for {len(self)} frames")
        frame = self.source[index // self.times]
        frame.frame_id = self.frame_ids[index]
        return frame


def _frame_ids(source: Sequence[Frame]) -> list[str]:
    ids = getattr(source, "frame_ids", None)
    return list(ids) if ids is not None else [source[i].frame_id for i in range(len(source))]


def check_source_config(cfg: SourceConfig, name: str) -> None:
    """Fail fast, naming the config key, on a root that does not exist or a missing field.

    Args:
        cfg: the block to check.
        name: its key in the config (e.g. ``"data.train"``), for the message.
    """
    if cfg.kind != "synthetic":
        if cfg.root is None:
            raise ValueError(f"{name}.root: required for kind '{cfg.kind}'")
        if not Path(cfg.root).is_dir():
            raise ValueError(f"{name}.root: dataset folder does not exist: {cfg.root}")
    if cfg.kind in ("kitti_odometry", "kitti360") and not cfg.sequences:
        raise ValueError(f"{name}.sequences: kind '{cfg.kind}' needs at least one sequence")
    if cfg.kind == "kitti_raw" and (cfg.date is None or not cfg.sequences):
        raise ValueError(f"{name}: kind 'kitti_raw' needs 'date' and 'sequences' (the drive numbers)")
    if cfg.kind == "synthetic" and cfg.num_frames < 1:
        raise ValueError(f"{name}.num_frames: must be >= 1, got {cfg.num_frames}")
    if cfg.repeat < 1:
        raise ValueError(f"{name}.repeat: must be >= 1, got {cfg.repeat}")
    if cfg.workers < 1:
        raise ValueError(f"{name}.workers: must be >= 1, got {cfg.workers}")
    if cfg.render_size is not None and len(cfg.render_size) != 2:
        raise ValueError(f"{name}.render_size: expected [H, W], got {cfg.render_size}")
    if cfg.rig_rotation_deg is not None and not 0.0 <= cfg.rig_rotation_deg <= 10.0:
        raise ValueError(
            f"{name}.rig_rotation_deg: must be within [0, 10] degrees, got {cfg.rig_rotation_deg}"
        )
    if cfg.camera_image is not None and cfg.camera_image not in ("photo", "depth"):
        raise ValueError(f"{name}.camera_image: must be 'photo' or 'depth', got {cfg.camera_image!r}")
    if cfg.rig is not None and cfg.rig not in ("kitti", "random"):
        raise ValueError(f"{name}.rig: must be 'kitti' or 'random', got {cfg.rig!r}")
    if cfg.pixel_budget is not None:
        check_pixel_budget(cfg.pixel_budget, f"{name}.pixel_budget")
    if cfg.scene_types is not None:
        from dxq_lightning.data.synthetic.scene_types import check_scene_types

        check_scene_types(cfg.scene_types, f"{name}.scene_types")


def build_source(cfg: SourceConfig) -> Sequence[Frame]:
    """Instantiate the reader a :class:`SourceConfig` describes."""
    from dxq_lightning.data import kitti, kitti360

    camera = cfg.camera or DEFAULT_CAMERA.get(cfg.kind)
    if cfg.kind == "kitti_odometry":
        source: Sequence[Frame] = kitti.KittiOdometry(cfg.root, cfg.sequences, camera=camera)
    elif cfg.kind == "kitti_object":
        source = kitti.KittiObject(cfg.root, split=cfg.split, velodyne=cfg.velodyne, camera=camera)
    elif cfg.kind == "kitti_raw":
        source = ConcatFrames([kitti.KittiRaw(cfg.root, cfg.date, d, camera=camera) for d in cfg.sequences])
    elif cfg.kind == "kitti360":
        source = ConcatFrames([kitti360.Kitti360(cfg.root, s, camera=camera) for s in cfg.sequences])
    elif cfg.kind == "synthetic":
        source = _synthetic_source(cfg)
    elif cfg.kind == "folder":
        from dxq_lightning.data.folder import RigFolder

        source = RigFolder(cfg.root)
    else:  # pragma: no cover - Literal type guards this
        raise ValueError(f"unknown source kind {cfg.kind!r}")
    if cfg.start or cfg.stop is not None or cfg.step != 1:
        source = SubsetFrames(source, cfg.start, cfg.stop, cfg.step)
    if cfg.repeat != 1:
        source = RepeatFrames(source, cfg.repeat)
    return source


def build_sources(cfgs: SourceConfig | Sequence[SourceConfig]) -> Sequence[Frame]:
    """One source from a config block or a list of them (concatenated, ids kept)."""
    if isinstance(cfgs, SourceConfig):
        return build_source(cfgs)
    sources = [build_source(c) for c in cfgs]
    return sources[0] if len(sources) == 1 else ConcatFrames(sources)


def _synthetic_source(cfg: SourceConfig) -> Sequence[Frame]:
    from dxq_lightning.data.synthetic import SyntheticScenes

    size = tuple(cfg.render_size) if cfg.render_size is not None else (375, 1242)
    # options left at None are not passed, so the recipe of an older cache stays unchanged
    options = {} if cfg.rig_rotation_deg is None else {"rig_rotation_deg": cfg.rig_rotation_deg}
    for key in ("camera_image", "rig", "pixel_budget", "scene_types"):
        if getattr(cfg, key) is not None:
            options[key] = getattr(cfg, key)
    scenes = SyntheticScenes(cfg.num_frames, seed=cfg.seed, image_size=size, scan=cfg.scan, **options)
    if cfg.root is None:
        return scenes
    from dxq_lightning.data.kitti import KittiObject
    from dxq_lightning.data.synthetic import write_kitti_object

    root = Path(cfg.root)
    marker = root / "COMPLETE"
    recipe = f"frames={cfg.num_frames} seed={cfg.seed} size={list(size)} scan={cfg.scan}"
    recipe += "".join(f" {k}={v}" for k, v in options.items()) + "\n"  # unchanged for old caches
    # Written once (DXQDataModule.prepare_data does this on rank 0) and read back; the marker
    # records the recipe, so a changed config regenerates instead of reusing. The lock beside the
    # folder makes a second run on the same folder wait for the first one's writing and then
    # reuse it, instead of deleting the scenes under it (two `dxq fit` or `dxq test` side by side).
    # A complete cache is read without the lock, so it may lie in a read-only folder.
    if not _cache_is_complete(marker, recipe):
        with _acquire_cache_lock(root):
            if not _cache_is_complete(marker, recipe):  # another run may have written it meanwhile
                write_kitti_object(scenes, root, overwrite=True, workers=cfg.workers)
                marker.write_text(recipe)
    return KittiObject(root, split="training")


def _acquire_cache_lock(root: Path):
    """The cache's lock, held (a context manager that releases it); a folder we cannot write is a DataError."""
    try:
        root.parent.mkdir(parents=True, exist_ok=True)
        return FileLock(cache_lock_path(root)).acquire()
    except OSError as err:
        raise DataError(
            root, f"cannot write the synthetic scene cache there ({err.strerror or err}); give a writable root"
        ) from None


def _cache_is_complete(marker: Path, recipe: str) -> bool:
    return marker.is_file() and marker.read_text() == recipe


def cache_lock_path(root: str | Path) -> Path:
    """The lock file that guards the writing of the scene cache ``root``: ``<root>.lock``, beside it."""
    root = Path(root)
    return root.with_name(root.name + ".lock")
