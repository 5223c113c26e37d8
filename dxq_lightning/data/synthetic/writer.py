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
import shutil
import signal
import tempfile
from collections.abc import Callable, Iterable, Sequence
from multiprocessing import get_context
from pathlib import Path

import cv2
import numpy as np

from dxq_lightning.data.errors import DataError
from dxq_lightning.data.files import path_kind
from dxq_lightning.data.frame import Frame
from dxq_lightning.safe_files import FolderTaken, atomic_write, publish_folder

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
    """Create an empty hidden staging folder for ``root/split``; returns it (the split folder to fill).

    A new ``root`` is staged whole beside it (``.ROOT.partial-*``, renamed to ``root`` by
    :func:`publish_output`); in an existing ``root`` (``overwrite``) only the split is staged
    (``root/.SPLIT.partial-*``), and replaces the old split folder as a whole.

    Raises:
        DataError: ``root`` exists and is not a folder, or is not empty and ``overwrite`` is off.
    """
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise DataError(root, f"output path exists and is {path_kind(root)}, not a folder")
    existing = root.is_dir() and any(root.iterdir())
    if existing and not overwrite:
        raise DataError(root, "output folder exists and is not empty (pass overwrite=True / --overwrite)")
    try:
        if existing:
            split_dir = Path(tempfile.mkdtemp(prefix=f".{split}.partial-", dir=root))
        else:
            root.parent.mkdir(parents=True, exist_ok=True)
            split_dir = Path(tempfile.mkdtemp(prefix=f".{root.name}.partial-", dir=root.parent)) / split
        for name in FOLDERS:
            (split_dir / name).mkdir(parents=True)
    except OSError as err:
        raise DataError(root, f"cannot write there ({err.strerror or err})") from None
    return split_dir


def _staged_root(root: Path, split_dir: Path) -> Path | None:
    """The staged copy of ``root`` when ``root`` is new, else None (only the split is staged)."""
    staged = split_dir.parent
    return (
        staged if staged.name.startswith(f".{root.name}.partial-") and staged.parent == root.parent else None
    )


def publish_output(root: str | Path, split: str, split_dir: Path) -> Path:
    """Rename the finished staging folder of :func:`prepare_output` into place; the published split folder.

    Raises:
        DataError: a new ``root`` was created by another run meanwhile (left as it is).
    """
    root = Path(root)
    staged = _staged_root(root, split_dir)
    try:
        if staged is not None:
            publish_folder(staged, root, overwrite=False)
            return root / split_dir.name
        publish_folder(split_dir, root / split, overwrite=True)
        return root / split
    except FolderTaken:
        raise DataError(
            root, "another run wrote a data set there while this one ran; left as it is"
        ) from None


def discard_output(root: str | Path, split_dir: Path) -> None:
    """Remove the staging folder of :func:`prepare_output` (after an error or an interrupt)."""
    staged = _staged_root(Path(root), split_dir)
    shutil.rmtree(staged if staged is not None else split_dir, ignore_errors=True)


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
    ``K`` and ``T_cam_lidar`` (frame ids become ``"<split>/NNNNNN"``). Everything is written
    into a hidden folder and renamed into place at the end: an error, Ctrl-C or SIGTERM (under
    ``dxq make-synthetic``) leaves no data set that looks complete.

    Args:
        frames: any sequence or iterable of frames (e.g. :class:`SyntheticScenes`).
        root: dataset root to create.
        split: split folder name.
        overwrite: allow a non-empty ``root`` (its ``split`` folder is replaced as a whole).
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
    if not split or Path(split).name != split or split.startswith("."):
        raise ValueError(f"split must be a plain folder name, got {split!r}")
    root = Path(root)
    split_dir = prepare_output(root, split, overwrite)
    try:
        count = _write_frames(frames, split_dir, on_frame, int(workers))
        staged = _staged_root(root, split_dir)
        if staged is not None:
            write_metadata(frames, staged, split, count)
        published = publish_output(root, split, split_dir)
        if staged is None:  # an existing root: its synthetic.json now describes the new split
            write_metadata(frames, root, split, count)
    except BaseException:
        discard_output(root, split_dir)
        raise
    return published


def _write_frames(frames, split_dir: Path, on_frame: Callable[[int], None] | None, workers: int) -> int:
    if workers == 1:
        count = 0
        for i, frame in enumerate(frames):
            write_frame(frame, split_dir, f"{i:06d}")
            count += 1
            if on_frame is not None:
                on_frame(i)
        return count
    # spawn, not fork: the parent may hold torch threads, which a forked child inherits badly
    with get_context("spawn").Pool(workers, _init_worker, (frames, split_dir)) as pool:
        for i in pool.imap_unordered(_write_one, range(len(frames))):
            if on_frame is not None:
                on_frame(i)
    return len(frames)


_WORKER_FRAMES: Sequence[Frame] | None = None
_WORKER_SPLIT_DIR: Path | None = None


def _init_worker(frames: Sequence[Frame], split_dir: Path) -> None:
    global _WORKER_FRAMES, _WORKER_SPLIT_DIR
    signal.signal(
        signal.SIGINT, signal.SIG_IGN
    )  # Ctrl-C is the parent's to handle (one message, no tracebacks)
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
    with atomic_write(path, "w") as f:
        f.write(json.dumps(meta, indent=2) + "\n")
    return path
