"""Procedural street scenes on disk: the round trip through the KITTI object reader, the
``dxq make-synthetic`` command, and the scene cache (the same files from one or two processes,
a run waiting for another's lock, an unwritable folder)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dxq_lightning.cli.make_synthetic import make_synthetic_main
from dxq_lightning.data.kitti import KittiObject
from dxq_lightning.data.synthetic import SyntheticScenes, write_kitti_object

SMALL = (64, 208)


def test_written_set_reads_back_through_kitti_object(tmp_path):
    scenes = SyntheticScenes(2, seed=11, image_size=SMALL, scan="fov")
    write_kitti_object(scenes, tmp_path / "set")
    reader = KittiObject(tmp_path / "set", split="training")
    assert len(reader) == 2
    for i in range(2):
        original, read = scenes[i], reader[i]
        np.testing.assert_array_equal(read.image, original.image)
        np.testing.assert_array_equal(read.points, original.points)
        np.testing.assert_array_equal(read.K, original.K)
        np.testing.assert_array_equal(read.T_cam_lidar, original.T_cam_lidar)
    keys = [
        line.split(":")[0]
        for line in (tmp_path / "set/training/calib/000000.txt").read_text().split("\n")
        if line
    ]
    assert keys == ["P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"]
    with pytest.raises(ValueError, match="not empty"):
        write_kitti_object(scenes, tmp_path / "set")


def test_make_synthetic_command(tmp_path, capsys):
    out = tmp_path / "cli"
    args = ["--out", str(out), "--frames", "2", "--seed", "3", "--image-size", "48", "160", "--fov-scan"]
    assert make_synthetic_main(args) == 0
    files = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert files == [
        "synthetic.json",
        "training/calib/000000.txt",
        "training/calib/000001.txt",
        "training/image_2/000000.png",
        "training/image_2/000001.png",
        "training/velodyne/000000.bin",
        "training/velodyne/000001.bin",
    ]
    first = (out / "training/velodyne/000001.bin").read_bytes()
    assert make_synthetic_main(args) == 2
    assert "not empty" in capsys.readouterr().err
    # two worker processes write the same bytes
    assert make_synthetic_main(args + ["--overwrite", "--workers", "2"]) == 0
    assert (out / "training/velodyne/000001.bin").read_bytes() == first
    expected = SyntheticScenes(2, seed=3, image_size=(48, 160), scan="fov")[1].points.tobytes()
    assert first == expected
    assert make_synthetic_main(["--frames", "2"]) == 2  # --out is required


def test_make_synthetic_writes_random_rigs_of_the_named_scene_types(tmp_path, capsys):
    out = tmp_path / "rigs"
    budget = 48 * 160
    args = ["--out", str(out), "--frames", "2", "--seed", "4", "--scan", "fov", "--rig", "random",
            "--pixel_budget", str(budget), "--scene_types", "suburb", "offroad"]  # fmt: skip
    assert make_synthetic_main(args) == 0
    reader = KittiObject(out, split="training")
    expected = SyntheticScenes(2, seed=4, scan="fov", rig="random", pixel_budget=budget, scene_types=["suburb", "offroad"])
    for i in range(2):  # each frame's own camera: its image size, K and extrinsic are the drawn rig's
        np.testing.assert_array_equal(reader[i].image, expected[i].image)
        np.testing.assert_array_equal(reader[i].K, expected[i].K)
        np.testing.assert_array_equal(reader[i].T_cam_lidar, expected[i].T_cam_lidar)
    assert make_synthetic_main(["--out", str(tmp_path / "x"), "--scene_types", "moon"]) == 2
    assert "--scene_types" in capsys.readouterr().err
    assert make_synthetic_main(["--out", str(tmp_path / "x"), "--rig", "random", "--pixel_budget", "10"]) == 2
    assert "--pixel_budget" in capsys.readouterr().err


def test_a_synthetic_cache_written_by_two_processes_holds_the_same_files(tmp_path):
    from dxq_lightning.data.sources import SourceConfig, build_source

    def cache(name, workers):
        cfg = SourceConfig(
            kind="synthetic", root=str(tmp_path / name), num_frames=3, seed=8, render_size=[48, 160], workers=workers
        )
        build_source(cfg)
        split = tmp_path / name / "training"
        return {p.relative_to(split).as_posix(): p.read_bytes() for p in sorted(split.rglob("*")) if p.is_file()}

    one, two = cache("one", 1), cache("two", 2)
    assert len(one) == 9 and one == two
    # the cache is a complete, reusable set: its marker is the same and a second build writes nothing
    assert (tmp_path / "one/COMPLETE").read_text() == (tmp_path / "two/COMPLETE").read_text()
    stamp = (tmp_path / "two/training/velodyne/000002.bin").stat().st_mtime_ns
    build_source(SourceConfig(kind="synthetic", root=str(tmp_path / "two"), num_frames=3, seed=8, render_size=[48, 160]))
    assert (tmp_path / "two/training/velodyne/000002.bin").stat().st_mtime_ns == stamp


def test_a_run_waits_for_the_scene_cache_another_run_is_writing(tmp_path):
    """Two runs on one cache folder: the second waits for the first one's lock, then reuses the
    complete cache instead of deleting the scenes under the writer (the race of two ``dxq fit``)."""
    import threading

    from filelock import FileLock

    from dxq_lightning.data.sources import SourceConfig, build_source, cache_lock_path

    root = tmp_path / "cache"
    cfg = SourceConfig(kind="synthetic", root=str(root), num_frames=2, seed=8, render_size=[48, 160])
    assert cache_lock_path(root) == tmp_path / "cache.lock"
    lock = FileLock(cache_lock_path(root))
    result = {}
    with lock:  # another run is writing
        reader = threading.Thread(target=lambda: result.setdefault("frames", build_source(cfg)))
        reader.start()
        reader.join(timeout=3.0)
        assert reader.is_alive() and not root.exists()  # it waits and writes nothing meanwhile
    reader.join(timeout=120.0)
    assert not reader.is_alive() and len(result["frames"]) == 2 and (root / "COMPLETE").is_file()
    # once written, a run reads it without waiting for the lock (a complete cache may be read-only)
    stamp = (root / "training/velodyne/000001.bin").stat().st_mtime_ns
    with lock:
        reader = threading.Thread(target=lambda: result.update(again=build_source(cfg)))
        reader.start()
        reader.join(timeout=60.0)
        assert not reader.is_alive() and len(result["again"]) == 2
    assert (root / "training/velodyne/000001.bin").stat().st_mtime_ns == stamp


def test_a_scene_cache_that_cannot_be_written_is_one_clear_error(tmp_path):
    from dxq_lightning.data.errors import DataError
    from dxq_lightning.data.sources import SourceConfig, build_source

    (tmp_path / "a_file").write_text("not a folder")
    cfg = SourceConfig(kind="synthetic", root=str(tmp_path / "a_file" / "cache"), num_frames=1, seed=8)
    with pytest.raises(DataError, match=r"a_file.cache: cannot write the synthetic scene cache there"):
        build_source(cfg)


def test_writer_workers_need_a_sequence_and_a_positive_count(tmp_path):
    scenes = SyntheticScenes(2, seed=1, image_size=SMALL, scan="fov")
    with pytest.raises(ValueError, match="workers must be >= 1"):
        write_kitti_object(scenes, tmp_path / "a", workers=0)
    with pytest.raises(ValueError, match="needs a sequence"):
        write_kitti_object(iter([scenes[0]]), tmp_path / "b", workers=2)


def test_make_synthetic_writes_depth_images_on_request(tmp_path):
    out = tmp_path / "depth"
    args = ["--out", str(out), "--frames", "1", "--seed", "3", "--image-size", "48", "160", "--fov-scan"]
    assert make_synthetic_main(args + ["--camera-image", "depth"]) == 0
    image = cv2.imread(str(out / "training/image_2/000000.png"))
    expected = SyntheticScenes(1, seed=3, image_size=(48, 160), scan="fov", camera_image="depth")[0].image
    np.testing.assert_array_equal(image[..., ::-1], expected)
    assert "camera_image='depth'" in (out / "synthetic.json").read_text()
