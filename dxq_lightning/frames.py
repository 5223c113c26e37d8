"""``load_frames``: the frames of a rig or KITTI folder, as ``dxq calibrate --data`` reads them."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

__all__ = ["load_frames"]


def load_frames(
    data: str | Path,
    kind: str = "auto",
    *,
    camera: str | None = None,
    date: str | None = None,
    drive: str | None = None,
    sequence: Sequence[str] | None = None,
    split: str = "training",
    velodyne: str = "velodyne",
):
    """The frames in ``data``, read on access: ``frames[i]`` is a :class:`~dxq_lightning.data.Frame`.

    A frame holds the camera image ``(H, W, 3)`` uint8, the LiDAR points ``(N, 4)`` float32
    (``x, y, z, intensity`` in the LiDAR frame), the intrinsics ``K`` ``(3, 3)`` and the data's own
    extrinsic ``T_cam_lidar`` ``(4, 4)``.

    Args:
        data: a rig folder (``images/``, ``points/``, ``calib.yaml``) or a KITTI dataset folder
            (KITTI raw: its root, a date or a drive folder); the same as ``dxq calibrate --data``.
        kind: the layout, or ``"auto"`` (detected from the folder).
        camera, date, drive, sequence, split, velodyne: as the ``dxq calibrate`` options of those
            names (default: the folder's own, else the only one).

    Raises:
        DataError: naming the folder, for an unknown layout or an ambiguous date, drive or sequence.
    """
    from dxq_lightning.data.layout import layout_source_config
    from dxq_lightning.data.sources import build_source

    config = layout_source_config(
        data, kind, date=date, drive=drive, sequences=list(sequence or []) or None,
        split=split, velodyne=velodyne, camera=camera,
    )  # fmt: skip
    return build_source(config)
