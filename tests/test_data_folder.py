"""RigFolder: an own rig's images/ + points/ + calib.yaml, every point format, clear errors.

References: the arrays the test wrote (point formats), OpenCV's own distortion model
(``cv2.projectPoints``) for undistortion, hand-written PCD headers per the PCL spec.
"""

import warnings

import cv2
import numpy as np
import pytest
import yaml

from dxq_lightning.data.errors import DataError
from dxq_lightning.data.folder import RigFolder, read_pcd, read_points
from dxq_lightning.data.sources import SourceConfig, build_source

H, W = 60, 100
K = np.array([[80.0, 0, 49.5], [0, 80.0, 29.5], [0, 0, 1]])
T_CAM_LIDAR = np.array([[0, -1, 0, 0.05], [0, 0, -1, -0.1], [1, 0, 0, -0.3], [0, 0, 0, 1.0]])


def points_array(n=50, seed=0, columns=4):
    rng = np.random.default_rng(seed)
    pts = np.stack(
        [rng.uniform(3, 30, n), rng.uniform(-5, 5, n), rng.uniform(-1, 2, n), rng.uniform(0, 1, n)], 1
    )
    return pts[:, :columns].astype(np.float32)


def pcd_header(fields, sizes, types, counts, n, data):
    return (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(fields)}\nSIZE {' '.join(map(str, sizes))}\nTYPE {' '.join(types)}\n"
        f"COUNT {' '.join(map(str, counts))}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
    )


def write_pcd_ascii(path, pts):
    body = "\n".join(" ".join(f"{v:.9g}" for v in row) for row in pts)
    path.write_text(
        pcd_header(["x", "y", "z", "intensity"], [4] * 4, ["F"] * 4, [1] * 4, len(pts), "ascii") + body + "\n"
    )


def write_pcd_binary_with_extras(path, pts):
    """x y z as F4, a padding field with COUNT 3, intensity as F8, ring as U2 (a Velodyne-style layout)."""
    dtype = np.dtype(
        [
            ("x", "<f4"),
            ("y", "<f4"),
            ("z", "<f4"),
            ("pad", "<u1", (3,)),
            ("intensity", "<f8"),
            ("ring", "<u2"),
        ]
    )
    rec = np.zeros(len(pts), dtype=dtype)
    rec["x"], rec["y"], rec["z"], rec["intensity"] = pts[:, 0], pts[:, 1], pts[:, 2], pts[:, 3]
    rec["ring"] = np.arange(len(pts)) % 64
    header = pcd_header(["x", "y", "z", "pad", "intensity", "ring"], [4, 4, 4, 1, 8, 2], ["F", "F", "F", "U", "F", "U"],
                        [1, 1, 1, 3, 1, 1], len(pts), "binary")  # fmt: skip
    path.write_bytes(header.encode() + rec.tobytes())


def write_calib(root, **overrides):
    calib = {"image_width": W, "image_height": H, "K": K.tolist(), "T_cam_lidar": T_CAM_LIDAR.tolist()}
    calib.update(overrides)
    calib = {k: v for k, v in calib.items() if v is not None}
    (root / "calib.yaml").write_text(yaml.safe_dump(calib))


def make_rig(root, n=3):
    """Frames 000000 (.bin), 000001 (.npy N x 3), 000002 (.pcd ascii); images png/jpg/png."""
    (root / "images").mkdir(parents=True)
    (root / "points").mkdir()
    write_calib(root)
    clouds = {}
    for i in range(n):
        image = np.random.default_rng(i).integers(0, 255, (H, W, 3), dtype=np.uint8)
        cv2.imwrite(str(root / "images" / f"{i:06d}.{'jpg' if i == 1 else 'png'}"), image)
        pts = points_array(seed=i)
        if i % 3 == 0:
            pts.tofile(root / "points" / f"{i:06d}.bin")
        elif i % 3 == 1:
            np.save(root / "points" / f"{i:06d}.npy", pts[:, :3])
            pts = pts.copy()
            pts[:, 3] = 0.0
        else:
            write_pcd_ascii(root / "points" / f"{i:06d}.pcd", pts)
        clouds[f"{i:06d}"] = pts
    return clouds


def test_frames_read_every_point_format(tmp_path):
    clouds = make_rig(tmp_path)
    rig = RigFolder(tmp_path)
    assert rig.frame_ids == ["000000", "000001", "000002"]
    for i, fid in enumerate(rig.frame_ids):
        frame = rig[i]
        assert frame.frame_id == fid and frame.camera == "camera"
        np.testing.assert_array_equal(frame.points, clouds[fid])
        np.testing.assert_array_equal(frame.K, K)
        np.testing.assert_array_equal(frame.T_cam_lidar, T_CAM_LIDAR)
        assert frame.image.shape == (H, W, 3)
    # The png frame is exactly the file's pixels (RGB order).
    bgr = cv2.imread(str(tmp_path / "images" / "000000.png"))
    np.testing.assert_array_equal(rig[0].image, bgr[..., ::-1])
    # build_source's "folder" kind is this reader.
    assert build_source(SourceConfig(kind="folder", root=str(tmp_path))).frame_ids == rig.frame_ids


def test_pcd_binary_with_extra_fields_and_counts(tmp_path):
    pts = points_array(40, seed=5)
    write_pcd_binary_with_extras(tmp_path / "a.pcd", pts)
    np.testing.assert_array_equal(read_pcd(tmp_path / "a.pcd"), pts)


def test_pcd_without_intensity_and_organised_nans(tmp_path):
    pts = points_array(6, seed=6, columns=3).astype(np.float64)
    pts[2] = np.nan  # organised clouds mark missing returns with NaN
    body = "\n".join(" ".join("nan" if np.isnan(v) else f"{v:.9g}" for v in row) for row in pts)
    (tmp_path / "b.pcd").write_text(
        pcd_header(["x", "y", "z"], [4] * 3, ["F"] * 3, [1] * 3, 6, "ascii") + body
    )
    out = read_points(tmp_path / "b.pcd")
    expected = np.delete(pts, 2, axis=0)
    np.testing.assert_allclose(out[:, :3], expected, rtol=1e-7)
    np.testing.assert_array_equal(out[:, 3], 0.0)


@pytest.mark.parametrize(
    "header, problem",
    [
        (
            pcd_header(["x", "y", "z"], [4] * 3, ["F"] * 3, [1] * 3, 2, "binary_compressed"),
            "binary_compressed",
        ),
        (pcd_header(["x", "y", "intensity"], [4] * 3, ["F"] * 3, [1] * 3, 2, "ascii"), "no field"),
        (pcd_header(["x", "y", "z"], [4] * 3, ["F"] * 3, [1] * 3, 100, "binary"), "100 points need"),
        ("not a point cloud at all\n", "no DATA line"),
    ],
)
def test_bad_pcd_files_name_the_file(tmp_path, header, problem):
    path = tmp_path / "bad.pcd"
    path.write_bytes(header.encode() + b"\x00" * 24)
    with pytest.raises(DataError, match=problem) as err:
        read_pcd(path)
    assert str(path) in str(err.value)


def test_npy_of_the_wrong_shape(tmp_path):
    np.save(tmp_path / "c.npy", np.zeros((10, 5), dtype=np.float32))
    with pytest.raises(DataError, match=r"\(N, 3\) or \(N, 4\)") as err:
        read_points(tmp_path / "c.npy")
    assert "c.npy" in str(err.value)


def test_unknown_point_format_names_the_file(tmp_path):
    make_rig(tmp_path)
    (tmp_path / "points" / "000003.ply").write_text("ply\n")
    with pytest.raises(DataError, match="unsupported point cloud format '.ply'") as err:
        RigFolder(tmp_path)
    assert "000003.ply" in str(err.value)


def test_mismatched_stems_name_the_folder_and_the_stems(tmp_path):
    make_rig(tmp_path, n=4)
    (tmp_path / "points" / "000003.bin").unlink()
    points_array().tofile(tmp_path / "points" / "000777.bin")
    with pytest.raises(DataError) as err:
        RigFolder(tmp_path)
    message = str(err.value)
    assert message.startswith(str(tmp_path))
    assert "4 images and 4 point clouds" in message and "000003" in message and "000777" in message
    with pytest.warns(UserWarning, match="000003"):
        rig = RigFolder(tmp_path, allow_unmatched=True)
    assert rig.frame_ids == ["000000", "000001", "000002"]


def test_two_files_with_one_stem(tmp_path):
    make_rig(tmp_path)
    np.save(tmp_path / "points" / "000000.npy", points_array())
    with pytest.raises(DataError, match="share the stem '000000'"):
        RigFolder(tmp_path)


@pytest.mark.parametrize(
    "overrides, problem",
    [
        ({"K": None}, "missing key 'K'"),
        ({"T_cam_lidar": None}, "missing key 'T_cam_lidar'"),
        ({"image_width": None}, "missing key 'image_width'"),
        ({"image_height": 60.5}, "positive integer"),
        ({"K": [1, 2, 3]}, "9 numbers"),
        ({"distortion": [0.1, 0.2, 0.3]}, "distortion' has 3 numbers"),
        ({"T_cam_lidar": np.diag([2.0, 1, 1, 1]).tolist()}, "not a rotation"),
    ],
)
def test_bad_calib_yaml_names_the_file_and_the_key(tmp_path, overrides, problem):
    make_rig(tmp_path)
    write_calib(tmp_path, **overrides)
    with pytest.raises(DataError, match=problem) as err:
        RigFolder(tmp_path)
    assert str(tmp_path / "calib.yaml") in str(err.value)


def test_image_size_must_match_calib_yaml(tmp_path):
    make_rig(tmp_path)
    write_calib(tmp_path, image_width=W + 8)
    rig = RigFolder(tmp_path)
    with pytest.raises(DataError, match=f"image is {W}x{H}") as err:
        rig[0]
    assert "000000.png" in str(err.value)


def test_ros_camera_info_names_are_accepted(tmp_path):
    make_rig(tmp_path)
    write_calib(tmp_path, K=None, camera_matrix={"rows": 3, "cols": 3, "data": K.reshape(-1).tolist()},
                distortion_coefficients={"rows": 1, "cols": 5, "data": [0, 0, 0, 0, 0]})  # fmt: skip
    rig = RigFolder(tmp_path)
    np.testing.assert_array_equal(rig.K, K)
    assert rig.distortion is None  # all-zero distortion: images used as they are


def test_undistortion_puts_a_point_where_the_new_pinhole_K_says(tmp_path):
    """Draw dots where OpenCV's distortion model projects 3D points; after undistortion each dot
    must sit where the frame's (new) pinhole K projects the same point."""
    h, w = 240, 320
    K0 = np.array([[200.0, 0, 161.0], [0, 205.0, 118.0], [0, 0, 1]])
    dist = np.array([-0.25, 0.08, 0.001, -0.0015, 0.0])
    rays = np.array([[x, y, 1.0] for x in (-0.55, 0.0, 0.5) for y in (-0.4, 0.05, 0.35)])
    distorted, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K0, dist)
    yy, xx = np.mgrid[0:h, 0:w]
    (tmp_path / "images").mkdir()
    (tmp_path / "points").mkdir()
    for k, (u, v) in enumerate(distorted[:, 0]):
        blob = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 2.0**2))
        cv2.imwrite(
            str(tmp_path / "images" / f"{k:02d}.png"),
            np.repeat((blob * 255).astype(np.uint8)[..., None], 3, 2),
        )
        points_array().tofile(tmp_path / "points" / f"{k:02d}.bin")
    calib = {"image_width": w, "image_height": h, "K": K0.tolist(), "distortion": dist.tolist(),
             "T_cam_lidar": T_CAM_LIDAR.tolist()}  # fmt: skip
    (tmp_path / "calib.yaml").write_text(yaml.safe_dump(calib))
    rig = RigFolder(tmp_path)
    assert not np.allclose(rig.K, K0)  # a new camera matrix (alpha = 0)
    for k, ray in enumerate(rays):
        frame = rig[k]
        g = frame.image[..., 0].astype(np.float64)
        g[g < 20] = 0  # the blob only
        centroid = np.array([(g * xx).sum() / g.sum(), (g * yy).sum() / g.sum()])
        expected = (frame.K @ ray)[:2] / (frame.K @ ray)[2]
        np.testing.assert_allclose(centroid, expected, atol=0.35)
    # The undistorted image has no black border (alpha = 0 keeps only valid pixels).
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        grey = np.full((h, w, 3), 200, np.uint8)
        cv2.imwrite(str(tmp_path / "images" / "00.png"), grey)
        border = rig[0].image
    assert border[[0, -1]].min() > 150 and border[:, [0, -1]].min() > 150
