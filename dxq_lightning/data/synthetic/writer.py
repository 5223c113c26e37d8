"""Write Frames to disk in the KITTI 3D-object layout, so the KITTI tools read them.

Layout: ``<root>/<split>/velodyne/NNNNNN.bin`` (float32 ``x, y, z, intensity``),
``<root>/<split>/image_2/NNNNNN.png`` and ``<root>/<split>/calib/NNNNNN.txt`` with the
lines ``P0 P1 P2 P3 R0_rect Tr_velo_to_cam Tr_imu_to_velo`` in KITTI's ``%.12e`` format.

The whole extrinsic goes into ``Tr_velo_to_cam``, ``R0_rect`` is the identity and
``P2 = [K | 0]``, so a KITTI object reader's ``offset(P2) @ R0_rect @ Tr_velo_to_cam``
is exactly the frame's ``T_cam_lidar``. Only ``image_2`` is written; ``P0``, ``P1`` and
``P3`` describe a KITTI-like stereo rig around it (for tools that expect them).
A ``synthetic.json`` at the root records what wrote the set.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from multiprocessing import get_context
from pathlib import Path

import cv2
import numpy as np

from dxq_lightning.data.errors import DataError
from dxq_lightning.data.frame import Frame

FOLDERS = ("velodyne", "image_2", "calib")
FRAME_SUFFIXES = {"velodyne": ".bin", "image_2": ".png", "calib": ".txt"}

# KITTI's camera 0 / 1 / 3 centres along x relative to camera 2 (metres): cam0 is ~6 cm
# to the right of cam2, cam1 0.54 m right of cam0, cam3 ~0.47 m right of cam2.
_STEREO_OFFSETS = {"P0": -0.06, "P1": -0.597, "P2": 0.0, "P3": -0.473}
_TR_IMU_TO_VELO = np.array(
    [
        [9.999976e-01, 7.553071e-04, -2.035826e-03, -8.086759e-01],
        [-7.854027e-04, 9.998898e-01, -1.482298e-02, 3.195559e-01],
        [2.024406e-03, 1.482454e-02, 9.998881e-01, -7.997231e-01],
    ]
)


def _line(key: str, values: np.ndarray) -> str:
    return f"{key}: " + " ".join(f"{v:.12e}" for v in np.asarray(values, np.float64).ravel())


def calib_text(K: np.ndarray, T_cam_lidar: np.ndarray) -> str:
    """The KITTI object calibration file of one frame (see the module docstring)."""
    lines = []
    for key, offset in _STEREO_OFFSETS.items():
        P = np.zeros((3, 4))
        P[:, :3] = K
        P[:, 3] = K @ np.array([offset, 0.0, 0.0])
        lines.append(_line(key, P))
    lines.append(_line("R0_rect", np.eye(3)))
    lines.append(_line("Tr_velo_to_cam", np.asarray(T_cam_lidar)[:3, :4]))
    lines.append(_line("Tr_imu_to_velo", _TR_IMU_TO_VELO))
    return "\n".join(lines) + "\n\n"


def write_frame(frame: Frame, split_dir: str | Path, stem: str) -> None:
    """Write one frame's ``.bin``, ``.png`` and calibration ``.txt`` under ``split_dir``."""
    split_dir = Path(split_dir)
    np.ascontiguousarray(frame.points, dtype=np.float32).tofile(split_dir / "velodyne" / f"{stem}.bin")
    path = split_dir / "image_2" / f"{stem}.png"
    if not cv2.imwrite(str(path), cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR)):
        raise DataError(path, "OpenCV could not write the PNG")
    (split_dir / "calib" / f"{stem}.txt").write_text(calib_text(frame.K, frame.T_cam_lidar))


def prepare_output(root: str | Path, split: str = "training", overwrite: bool = False) -> Path:
    """Create ``root/split/{velodyne,image_2,calib}``; returns the split folder.

    Raises:
        DataError: ``root`` exists and is not empty, unless ``overwrite`` (then the frame
            files of those three folders are removed first; nothing else is touched).
    """
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise DataError(root, "output path exists and is not a folder")
    if root.is_dir() and any(root.iterdir()) and not overwrite:
        raise DataError(root, "output folder exists and is not empty (pass overwrite=True / --overwrite)")
    split_dir = root / split
    for name in FOLDERS:
        folder = split_dir / name
        folder.mkdir(parents=True, exist_ok=True)
        for old in folder.glob("*" + FRAME_SUFFIXES[name]):
            old.unlink()
    return split_dir


def write_kitti_object(
    frames: Sequence[Frame] | Iterable[Frame],
    root: str | Path,
    split: str = "training",
    overwrite: bool = False,
    on_frame: Callable[[int], None] | None = None,
    workers: int = 1,
) -> Path:
    """Write a Frame source to ``root`` in the KITTI object layout.

    Frame ``i`` (in iteration order) becomes ``NNNNNN = i`` zero-padded to 6 digits.
    The result reads back with ``KittiObject(root, split)`` to the same images, points,
    ``K`` and ``T_cam_lidar`` (frame ids become ``"<split>/NNNNNN"``).

    Args:
        frames: any sequence or iterable of frames (e.g. :class:`SyntheticScenes`).
        root: dataset root to create.
        split: split folder name.
        overwrite: allow a non-empty ``root`` (its old frames of ``split`` are removed).
        on_frame: called with the frame number after each frame is written (progress bars;
            with ``workers > 1`` in the order the frames finish).
        workers: processes that make and write the frames. Above 1, ``frames`` must be a
            picklable sequence (such as :class:`SyntheticScenes`, whose frames are made on
            access): each process makes its own frames, so the files are the same for any count.

    Returns:
        The split folder.
    """
    if int(workers) < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if workers > 1 and not isinstance(frames, Sequence):
        raise ValueError("workers > 1 needs a sequence of frames (an iterable is read once, in order)")
    split_dir = prepare_output(root, split, overwrite)
    if workers == 1:
        count = 0
        for i, frame in enumerate(frames):
            write_frame(frame, split_dir, f"{i:06d}")
            count += 1
            if on_frame is not None:
                on_frame(i)
    else:
        count = len(frames)
        # spawn, not fork: the parent may hold torch threads, which a forked child inherits badly
        with get_context("spawn").Pool(int(workers), _init_worker, (frames, split_dir)) as pool:
            for i in pool.imap_unordered(_write_one, range(count)):
                if on_frame is not None:
                    on_frame(i)
    write_metadata(frames, root, split, count)
    return split_dir


_WORKER_FRAMES: Sequence[Frame] | None = None
_WORKER_SPLIT_DIR: Path | None = None


def _init_worker(frames: Sequence[Frame], split_dir: Path) -> None:
    global _WORKER_FRAMES, _WORKER_SPLIT_DIR
    _WORKER_FRAMES, _WORKER_SPLIT_DIR = frames, split_dir


def _write_one(index: int) -> int:
    write_frame(_WORKER_FRAMES[index], _WORKER_SPLIT_DIR, f"{index:06d}")
    return index


def write_metadata(frames: object, root: str | Path, split: str, count: int) -> Path:
    """Write ``root/synthetic.json``: what wrote the set, from which source, how many frames."""
    meta = {"writer": "dxq_lightning.data.synthetic", "split": split, "frames": count, "source": repr(frames)}
    if type(frames).__name__ == "SyntheticScenes":
        meta.update(synthetic=True, note="procedurally generated street scenes, not real sensor data")
    path = Path(root) / "synthetic.json"
    path.write_text(json.dumps(meta, indent=2) + "\n")
    return path
