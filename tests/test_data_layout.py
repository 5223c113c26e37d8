"""``data.layout``: a folder's reader told from its files; KITTI raw at its root, date or drive level."""

from __future__ import annotations

from pathlib import Path

import pytest

from dxq_lightning.data.errors import DataError
from dxq_lightning.data.layout import LAYOUTS, DataLayout, detect_layout, layout_source_config
from dxq_lightning.data.sources import build_source

RAW_DRIVE = Path("2011_09_26") / "2011_09_26_drive_unknown_sync"


@pytest.mark.real_data
def test_kitti_layouts_are_detected(data_root):
    assert detect_layout(data_root / "kitti_raw") == DataLayout("kitti_raw", data_root / "kitti_raw")
    assert detect_layout(data_root / "kitti_object").kind == "kitti_object"
    assert detect_layout(data_root / "kitti360").kind == "kitti360"
    assert detect_layout(data_root / "kitti_odometry_from_raw").kind == "kitti_odometry"
    cfg = layout_source_config(data_root / "kitti_raw", "kitti_raw")
    assert (cfg.date, cfg.sequences) == ("2011_09_26", ["unknown"])  # the only date and drive
    assert layout_source_config(data_root / "kitti360", "kitti360").sequences == ["2013_05_28_drive_unknown_sync"]
    assert layout_source_config(data_root / "kitti_odometry_from_raw", "kitti_odometry").sequences == ["99"]


@pytest.mark.real_data
@pytest.mark.parametrize("level", ["root", "date", "drive"])
def test_kitti_raw_is_read_from_its_root_date_or_drive_folder(data_root, level):
    root = data_root / "kitti_raw"
    folder = {"root": root, "date": root / RAW_DRIVE.parent, "drive": root / RAW_DRIVE}[level]
    layout = detect_layout(folder)
    assert (layout.kind, layout.root) == ("kitti_raw", root)
    assert layout.date == (None if level == "root" else "2011_09_26")
    assert layout.drive == ("unknown" if level == "drive" else None)
    cfg = layout_source_config(folder)
    assert (cfg.kind, Path(cfg.root), cfg.date, cfg.sequences) == ("kitti_raw", root, "2011_09_26", ["unknown"])
    # the same frames as the root read with the date and drive spelt out (the files' own listing)
    frames = build_source(cfg)
    stems = sorted(p.stem for p in (root / RAW_DRIVE / "velodyne_points" / "data").glob("*.bin"))
    assert frames.frame_ids == [f"{RAW_DRIVE.name}/{s}" for s in stems]
    # an explicit kind resolves the level too; a drive other than the folder's own is refused
    assert layout_source_config(folder, "kitti_raw").sequences == ["unknown"]
    if level == "drive":
        with pytest.raises(DataError, match="2011_09_26_drive_unknown_sync: names drive unknown, but --drive 0005"):
            layout_source_config(folder, drive="0005")


def _raw_date(root: Path, drives: list[str]) -> Path:
    date = root / "2011_09_26"
    date.mkdir(parents=True)
    (date / "calib_cam_to_cam.txt").write_text("")
    for d in drives:
        (date / f"2011_09_26_drive_{d}_sync").mkdir()
    return date


def test_two_drives_need_a_choice(tmp_path):
    date = _raw_date(tmp_path / "raw", ["0001", "0005"])
    with pytest.raises(DataError, match=r"2011_09_26: holds 2 drives \(0001, 0005\); choose one with --drive"):
        layout_source_config(date)
    assert layout_source_config(date, drive="0005").sequences == ["0005"]
    assert layout_source_config(date / "2011_09_26_drive_0001_sync").sequences == ["0001"]


def test_an_unknown_folder_says_what_was_expected(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError) as err:
        detect_layout(tmp_path / "empty")
    message = str(err.value)
    assert message.startswith(str(tmp_path / "empty")) and "calib.yaml" in message and "drive folder" in message
    with pytest.raises(DataError, match="folder does not exist"):
        detect_layout(tmp_path / "missing")
    with pytest.raises(DataError, match="unknown layout 'kitti'"):
        detect_layout(tmp_path / "empty", "kitti")


def test_layouts_are_the_source_kinds_that_live_in_folders():
    assert set(LAYOUTS) == {"folder", "kitti_raw", "kitti_odometry", "kitti_object", "kitti360"}
