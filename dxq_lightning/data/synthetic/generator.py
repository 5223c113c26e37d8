"""``SyntheticScenes``: a Frame source of procedural street scenes, generated on access."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from dxq_lightning.data.frame import Frame
from dxq_lightning.data.synthetic.camera import CAMERA_IMAGES, CameraRender, depth_shaded_image, render_camera
from dxq_lightning.data.synthetic.lidar import Scan, camera_view_rays, scan_lidar
from dxq_lightning.data.synthetic.lidar_models import HDL64E
from dxq_lightning.data.synthetic.random_rig import (
    DEFAULT_PIXEL_BUDGET,
    RIG_FACTORS,
    RigDraw,
    check_rig_factors,
    draw_rig,
)
from dxq_lightning.data.synthetic.rig import RIG_ROTATION_DEG, kitti_extrinsic, kitti_intrinsics
from dxq_lightning.data.synthetic.scene import LIDAR_HEIGHT, Scene
from dxq_lightning.data.synthetic.scene_types import check_scene_types, generate_typed_scene

CAMERA = "image_2"
RIGS = ("kitti", "random")


@dataclass
class SyntheticSample:
    """A generated frame with everything known by construction.

    Attributes:
        frame: the :class:`Frame` (what any reader returns).
        scene: the world it was rendered from.
        camera: the image's per-pixel depth, primitive and material.
        scan: the scan's per-point primitive, material, beam and azimuth column.
        rig: the drawn rig (``rig="random"``), ``None`` for the KITTI-like rig.
    """

    frame: Frame
    scene: Scene
    camera: CameraRender
    scan: Scan
    rig: RigDraw | None = None


def _rigid_inverse(T: np.ndarray) -> np.ndarray:
    inv = np.eye(4)
    inv[:3, :3] = T[:3, :3].T
    inv[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return inv


def _streams(seed: int, index: int) -> list[np.random.Generator]:
    """The scene, rig, camera and LiDAR generators of frame ``index`` of the set ``seed``."""
    # default_rng([seed, index]) seeds from this SeedSequence; its children are the
    # streams (Generator.spawn needs NumPy >= 1.25)
    return [np.random.default_rng(s) for s in np.random.SeedSequence([seed, index]).spawn(4)]


def generate_sample(
    seed: int,
    index: int,
    image_size: tuple[int, int] = (375, 1242),
    scan: Literal["full", "fov"] = "full",
    shadows: bool = True,
    rig_rotation_deg: float = RIG_ROTATION_DEG,
    camera_image: Literal["photo", "depth"] = "photo",
    rig: Literal["kitti", "random"] = "kitti",
    pixel_budget: int = DEFAULT_PIXEL_BUDGET,
    scene_types: Sequence[str] = ("street",),
    rig_factors: Sequence[str] = RIG_FACTORS,
    rig_index: int | None = None,
) -> SyntheticSample:
    """Generate frame ``index`` of the set ``seed`` (a pure function of its arguments).

    The scene and rig come from ``numpy.random.default_rng([seed, index])`` (the scene
    does not depend on ``image_size``, ``scan`` or ``camera_image``); sensor noise is drawn
    from streams spawned from it. ``camera_image="depth"`` replaces the photograph by
    :func:`~dxq_lightning.data.synthetic.camera.depth_shaded_image` of the camera's depth.
    ``rig="random"`` draws the camera, the LiDAR and the mount per frame
    (:func:`~dxq_lightning.data.synthetic.random_rig.draw_rig`); the image then has the drawn
    camera's aspect at ``pixel_budget`` pixels and ``image_size`` is not used; ``rig_factors`` draws only
    some of camera, LiDAR and mount, the others the KITTI-like rig's. ``rig_index``: draw the rig (``K``,
    the extrinsic, a random rig's sensors and mount) as frame ``rig_index`` does instead of as frame
    ``index`` (None: its own), so that frames can share one rig.
    """
    scene_rng, rig_rng, camera_rng, lidar_rng = _streams(seed, index)
    if rig_index is not None:
        rig_rng = _streams(seed, int(rig_index))[1]
    scene = generate_typed_scene(scene_rng, scene_types)
    drawn, lidar_model = None, HDL64E
    if rig == "random":
        drawn = draw_rig(rig_rng, pixel_budget, rig_rotation_deg, rig_factors)
        image_size, K, T_cam_lidar, lidar_model = drawn.image_size, drawn.K, drawn.T_cam_lidar, drawn.lidar
        T_world_lidar = scene.T_world_lidar.copy()
        T_world_lidar[2, 3] += drawn.lidar_height - LIDAR_HEIGHT
        scene = replace(scene, T_world_lidar=T_world_lidar)
    else:
        K = kitti_intrinsics(image_size, rig_rng)
        T_cam_lidar = kitti_extrinsic(rig_rng, rig_rotation_deg)
    T_world_cam = scene.T_world_lidar @ _rigid_inverse(T_cam_lidar)
    render = render_camera(scene, K, T_world_cam, image_size, camera_rng, shadows=shadows)
    if camera_image == "depth":
        render = replace(render, image=depth_shaded_image(render.depth))
    view = camera_view_rays(K, T_cam_lidar, image_size, model=lidar_model) if scan == "fov" else None
    lidar = scan_lidar(scene, int(lidar_rng.integers(0, 2**31 - 1)), view, lidar_model)
    frame = Frame(
        image=render.image,
        points=lidar.points,
        K=K,
        T_cam_lidar=T_cam_lidar,
        frame_id=f"synthetic/s{seed}/{index:06d}",
        camera=CAMERA,
    )
    return SyntheticSample(frame, scene, render, lidar, drawn)


class SyntheticScenes(Sequence):
    """Procedural LiDAR-camera street scenes with exact ground truth, no files needed.

    Each frame is ray-cast when indexed: a street (road, lane markings, kerbs, buildings
    with windows and doors, poles, signs, trees, cars, pedestrians) under a random sun,
    seen by a KITTI-like camera (``image_2``) and an HDL-64E-like LiDAR mounted 1.73 m
    above the road, with per-frame variation of ``K`` and of the true extrinsic.
    Frame ``i`` depends only on ``(seed, i)`` and the options: the same in every process,
    worker and access order.

    Args:
        num_frames: length of the set.
        seed: set seed; use different seeds for train / val / test.
        image_size: ``(H, W)`` of the images; ``K`` keeps KITTI's field of view.
        scan: ``"full"`` (360 degrees, ~100-130k points) or ``"fov"`` (only the rays that
            can reach the image plus a margin, like ``velodyne_reduced``; much faster).
        shadows: render sun shadows.
        rig_rotation_deg: spread (one standard deviation per axis, degrees) of the true
            camera rotation about the nominal KITTI rig. The default, 0.6, is KITTI-like: the true
            extrinsic is nearly the same in every frame. A model can then learn that extrinsic and
            read a perturbation off the LiDAR's own scan pattern in the depth image, without
            looking at the camera image (docs/experiments.md; ``benchmarks/image_swap_control.py``).
            A few degrees takes that shortcut away.
        camera_image: ``"photo"`` (default) or ``"depth"``: the camera's own depth as a grey image
            (:func:`~dxq_lightning.data.synthetic.camera.depth_shaded_image`), a diagnostic that
            takes the cross-modal part out of the matching. The scan and the geometry are the same.
        rig: ``"kitti"`` (default: the KITTI-like camera and HDL-64E above) or ``"random"``: every
            frame draws its own camera (field of view, aspect, principal point), LiDAR (16 to 128
            beams) and mount (:mod:`~dxq_lightning.data.synthetic.random_rig`); ``image_size`` is
            then replaced by the drawn camera's aspect at ``pixel_budget`` pixels.
        pixel_budget: ``rig="random"``: pixels of every image (multiples of 8 per side).
        scene_types: the kinds of scene drawn from, uniformly: ``street`` (default), ``highway``,
            ``parking``, ``offroad``, ``suburb`` (:mod:`~dxq_lightning.data.synthetic.scene_types`).
        rig_factors: ``rig="random"``: what each frame draws, a subset of ``("camera", "lidar", "mount")``
            (default: all); the others are the KITTI-like rig's.
        shared_rig: every frame has frame 0's rig (the same ``K``, true extrinsic and, with
            ``rig="random"``, sensors and mount): one physical rig seen in many scenes, as a real
            calibration sees it. Default False: each frame draws its own (training, where variety matters).
    """

    def __init__(
        self,
        num_frames: int,
        seed: int = 0,
        image_size: tuple[int, int] = (375, 1242),
        scan: Literal["full", "fov"] = "full",
        shadows: bool = True,
        rig_rotation_deg: float = RIG_ROTATION_DEG,
        camera_image: Literal["photo", "depth"] = "photo",
        rig: Literal["kitti", "random"] = "kitti",
        pixel_budget: int = DEFAULT_PIXEL_BUDGET,
        scene_types: Sequence[str] = ("street",),
        rig_factors: Sequence[str] = RIG_FACTORS,
        shared_rig: bool = False,
    ) -> None:
        if int(num_frames) < 0:
            raise ValueError(f"num_frames must be >= 0, got {num_frames}")
        if len(image_size) != 2 or min(int(image_size[0]), int(image_size[1])) < 8:
            raise ValueError(f"image_size must be (H, W) with both >= 8, got {image_size}")
        if scan not in ("full", "fov"):
            raise ValueError(f"scan must be 'full' or 'fov', got {scan!r}")
        if not 0.0 <= float(rig_rotation_deg) <= 10.0:
            raise ValueError(f"rig_rotation_deg must be within [0, 10] degrees, got {rig_rotation_deg}")
        if camera_image not in CAMERA_IMAGES:
            raise ValueError(f"camera_image must be one of {CAMERA_IMAGES}, got {camera_image!r}")
        if rig not in RIGS:
            raise ValueError(f"rig must be one of {RIGS}, got {rig!r}")
        if not 64 * 64 <= int(pixel_budget) <= 1920 * 1200:
            raise ValueError(f"pixel_budget must be within [{64 * 64}, {1920 * 1200}], got {pixel_budget}")
        self.rig = rig
        self.rig_factors = check_rig_factors(rig_factors)
        self.pixel_budget = int(pixel_budget)
        self.scene_types = check_scene_types(scene_types)
        self.rig_rotation_deg = float(rig_rotation_deg)
        self.camera_image = camera_image
        self.num_frames = int(num_frames)
        self.seed = int(seed)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.scan = scan
        self.shadows = bool(shadows)
        self.shared_rig = bool(shared_rig)

    def __len__(self) -> int:
        return self.num_frames

    def _index(self, index: int) -> int:
        i = int(index)
        if i < 0:
            i += self.num_frames
        if not 0 <= i < self.num_frames:
            raise IndexError(f"frame index {index} out of range for {self.num_frames} synthetic frames")
        return i

    @property
    def frame_ids(self) -> list[str]:
        """``"synthetic/s<seed>/<index:06d>"`` of every frame."""
        return [f"synthetic/s{self.seed}/{i:06d}" for i in range(self.num_frames)]

    def rig_of(self, index: int) -> RigDraw | None:
        """Frame ``index``'s drawn rig without rendering the frame (``None`` for the KITTI-like rig)."""
        if self.rig == "kitti":
            return None
        i = self._index(index)
        rng = _streams(self.seed, 0 if self.shared_rig else i)[1]
        return draw_rig(rng, self.pixel_budget, self.rig_rotation_deg, self.rig_factors)

    def image_size_of(self, index: int) -> tuple[int, int]:
        """``(H, W)`` of frame ``index``'s image, without rendering it (random rigs draw only the rig)."""
        rig = self.rig_of(index)
        return self.image_size if rig is None else rig.image_size

    def sample(self, index: int) -> SyntheticSample:
        """The frame with its ground truth (scene, depth and primitive maps, per-point labels)."""
        return generate_sample(
            self.seed,
            self._index(index),
            self.image_size,
            self.scan,
            self.shadows,
            self.rig_rotation_deg,
            self.camera_image,
            self.rig,
            self.pixel_budget,
            self.scene_types,
            self.rig_factors,
            0 if self.shared_rig else None,
        )

    def __getitem__(self, index):  # type: ignore[override]
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(self.num_frames))]
        return self.sample(index).frame

    def __repr__(self) -> str:
        return (
            f"SyntheticScenes(num_frames={self.num_frames}, seed={self.seed}, "
            f"image_size={self.image_size}, scan={self.scan!r}, shadows={self.shadows}, "
            f"rig_rotation_deg={self.rig_rotation_deg}, camera_image={self.camera_image!r}, "
            f"rig={self.rig!r}, pixel_budget={self.pixel_budget}, scene_types={list(self.scene_types)}"
            # only when not the default, so that the caches of the sets written before it keep their key
            + ("" if self.rig_factors == RIG_FACTORS else f", rig_factors={list(self.rig_factors)}")
            + (", shared_rig=True" if self.shared_rig else "")
            + ")"
        )
