"""Which reader a folder needs: a rig folder or one of the KITTI layouts, told from its files.

:func:`detect_layout` looks at a folder and says what it is; :func:`layout_source_config` turns it
into the :class:`~dxq_lightning.data.sources.SourceConfig` of its reader, filling the date, drive
or sequence when the folder holds only one. A KITTI raw folder may be given at any of its three
levels: the root (``kitti_raw/``), a date (``kitti_raw/2011_09_26``) or a drive
(``kitti_raw/2011_09_26/2011_09_26_drive_0005_sync``).
"""

from __future__ import annotations

import re
import typing
from dataclasses import dataclass
from pathlib import Path

from dxq_lightning.data.errors import DataError
from dxq_lightning.data.sources import SourceConfig, SourceKind

__all__ = ["LAYOUTS", "DataLayout", "detect_layout", "layout_source_config"]

LAYOUTS: tuple[str, ...] = tuple(k for k in typing.get_args(SourceKind) if k != "synthetic")
"""The source kinds that live in a folder (every kind but ``synthetic``)."""

DATE_PATTERN = re.compile(r"^\d{4}_\d{2}_\d{2}$")
DRIVE_PATTERN = re.compile(r"^(\d{4}_\d{2}_\d{2})_drive_(.+)_sync$")
RAW_CALIBRATION = "calib_cam_to_cam.txt"

EXPECTED = (
    "expected a rig folder (calib.yaml), a KITTI odometry root (sequences/), a KITTI-360 root "
    "(data_2d_raw/), a KITTI raw root, date folder (<date>/calib_cam_to_cam.txt) or drive folder "
    "(<date>/<date>_drive_<n>_sync), or a KITTI object root (training/calib/)"
)


@dataclass(frozen=True)
class DataLayout:
    """A folder's layout.

    Attributes:
        kind: one of :data:`LAYOUTS`.
        root: the dataset root its reader takes (for KITTI raw: above the date folders).
        date: KITTI raw: the date the folder names (a date or drive folder), else None.
        drive: KITTI raw: the drive the folder names (a drive folder), else None.
    """

    kind: str
    root: Path
    date: str | None = None
    drive: str | None = None


def _kitti_raw_levels(path: Path) -> DataLayout | None:
    """``path`` as a KITTI raw drive, date or root folder; None when it is none of them."""
    drive = DRIVE_PATTERN.match(path.name)
    if drive and (path.parent / RAW_CALIBRATION).is_file():
        return DataLayout("kitti_raw", path.parent.parent, drive.group(1), drive.group(2))
    if DATE_PATTERN.match(path.name) and (path / RAW_CALIBRATION).is_file():
        return DataLayout("kitti_raw", path.parent, path.name)
    if any(d.is_dir() and DATE_PATTERN.match(d.name) and (d / RAW_CALIBRATION).is_file() for d in path.iterdir()):
        return DataLayout("kitti_raw", path)
    return None


def detect_layout(path: str | Path, kind: str = "auto") -> DataLayout:
    """The layout of the folder ``path`` (``kind="auto"``), or the given ``kind`` resolved on it.

    Raises:
        DataError: naming ``path``, when it is not a folder, the layout cannot be told (saying
            what was expected) or ``kind`` is unknown.
    """
    path = Path(path)
    if not path.is_dir():
        raise DataError(path, "folder does not exist")
    if kind != "auto":
        if kind not in LAYOUTS:
            raise DataError(path, f"unknown layout {kind!r}; known: {', '.join(LAYOUTS)}")
        raw = _kitti_raw_levels(path) if kind == "kitti_raw" else None
        return raw or DataLayout(kind, path)
    if (path / "calib.yaml").is_file():
        return DataLayout("folder", path)
    if (path / "sequences").is_dir():
        return DataLayout("kitti_odometry", path)
    if (path / "data_2d_raw").is_dir():
        return DataLayout("kitti360", path)
    raw = _kitti_raw_levels(path)
    if raw is not None:
        return raw
    if any((path / s / "calib").is_dir() for s in ("training", "testing")):
        return DataLayout("kitti_object", path)
    raise DataError(path, f"cannot tell the data layout: {EXPECTED}; name it (kind=..., dxq calibrate --kind)")


def _only(choices: list[str], what: str, option: str, where: Path) -> str:
    if len(choices) == 1:
        return choices[0]
    found = ", ".join(choices) if choices else "none"
    raise DataError(where, f"holds {len(choices)} {what} ({found}); choose one with {option}")


def _given(value: str | None, from_path: str | None, option: str, path: Path) -> str | None:
    if value is not None and from_path is not None and str(value) != from_path:
        raise DataError(path, f"names {option.lstrip('-')} {from_path}, but {option} {value} was given")
    return from_path if from_path is not None else value


def layout_source_config(
    path: str | Path,
    kind: str = "auto",
    *,
    date: str | None = None,
    drive: str | None = None,
    sequences: list[str] | None = None,
    split: str = "training",
    velodyne: str = "velodyne",
    camera: str | None = None,
) -> SourceConfig:
    """The :class:`SourceConfig` of the folder ``path``, filling a unique date, drive or sequence.

    Args:
        path: a rig folder or a KITTI dataset folder (KITTI raw: its root, a date or a drive).
        kind: the layout, or ``"auto"`` (:func:`detect_layout`).
        date, drive: KITTI raw (default: the folder's own, else the only one).
        sequences: KITTI odometry / KITTI-360 (default: the only one).
        split, velodyne: KITTI object.
        camera: the camera folder (default per kind).

    Raises:
        DataError: naming the folder, for an unknown layout or an ambiguous date, drive or sequence.
    """
    layout = detect_layout(path, kind)
    root, kind = layout.root, layout.kind
    if kind == "folder":
        return SourceConfig(kind="folder", root=str(root))
    if kind == "kitti_raw":
        where = Path(path)
        date = _given(date, layout.date, "--date", where) or _only(
            sorted(d.name for d in root.iterdir() if d.is_dir() and DATE_PATTERN.match(d.name)), "dates", "--date", root
        )
        date_dir = root / date
        found = [m.group(2) for d in date_dir.glob(f"{date}_drive_*_sync") if (m := DRIVE_PATTERN.match(d.name))]
        drive = _given(drive, layout.drive, "--drive", where) or _only(sorted(found), "drives", "--drive", date_dir)
        return SourceConfig(kind=kind, root=str(root), date=date, sequences=[str(drive)], camera=camera)
    if kind in ("kitti_odometry", "kitti360"):
        base = root / ("sequences" if kind == "kitti_odometry" else "data_2d_raw")
        if not sequences:
            names = sorted(d.name for d in base.iterdir() if d.is_dir()) if base.is_dir() else []
            sequences = [_only(names, "sequences", "--sequence", base)]
        return SourceConfig(kind=kind, root=str(root), sequences=list(sequences), camera=camera)
    return SourceConfig(kind=kind, root=str(root), split=split, velodyne=velodyne, camera=camera)
