"""CalibrationDataset: K follows the resize, perturbations are reproducible, batches pad."""

import numpy as np
import pytest
import torch

from dxq_lightning.data.dataset import (
    CalibrationDataset,
    collate_calibration,
    perturbation_parameters_of,
    resize_to_cover,
)
from dxq_lightning.data.errors import DataError
from dxq_lightning.data.frame import Frame

K_KITTI = np.array([[721.5, 0, 609.6], [0, 721.5, 172.9], [0, 0, 1.0]])
T_AXES = np.array([[0, -1, 0, 0.0], [0, 0, -1, -0.08], [1, 0, 0, -0.27], [0, 0, 0, 1]])


class TinySource:
    """A few hand-made frames: points on walls in front of a KITTI-like camera."""

    def __init__(self, n=4, empty=()):
        self.n, self.empty = n, set(empty)
        self.frame_ids = [f"tiny/{i:03d}" for i in range(n)]

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        rng = np.random.default_rng(i)
        m = 5000
        pts = np.stack(
            [rng.uniform(5, 40, m), rng.uniform(-15, 15, m), rng.uniform(-1.5, 2.5, m), rng.uniform(0, 1, m)],
            1,
        )
        if i in self.empty:
            pts[:, 0] *= -1  # everything behind the camera
        image = rng.integers(0, 255, (375, 1242, 3), dtype=np.uint8)
        return Frame(image, pts.astype(np.float32), K_KITTI, T_AXES, self.frame_ids[i], "image_2")


def test_resize_to_cover_moves_a_blob_where_the_new_K_says():
    h, w = 375, 1242
    u0, v0 = 700.3, 150.7
    yy, xx = np.mgrid[0:h, 0:w]
    blob = np.exp(-((xx - u0) ** 2 + (yy - v0) ** 2) / (2 * 6.0**2))
    image = np.repeat((blob * 255).astype(np.uint8)[..., None], 3, axis=2)
    K = K_KITTI.copy()
    ray = np.linalg.inv(K) @ np.array([u0, v0, 1.0])  # the 3-D direction seen at the blob
    for size in [(128, 416), (256, 832), (376, 1248)]:
        out, K2 = resize_to_cover(image, K, size)
        assert out.shape == (*size, 3)
        g = out[..., 0].astype(np.float64)
        gy, gx = np.mgrid[0 : size[0], 0 : size[1]]
        centroid = np.array([(g * gx).sum() / g.sum(), (g * gy).sum() / g.sum()])
        expected = (K2 @ ray)[:2] / (K2 @ ray)[2]
        np.testing.assert_allclose(centroid, expected, atol=0.15)


def test_test_perturbations_are_fixed_and_range_bounded():
    a = CalibrationDataset(TinySource(), image_size=(128, 416), split="test", seed=3)
    b = CalibrationDataset(TinySource(), image_size=(128, 416), split="test", seed=3)
    c = CalibrationDataset(TinySource(), image_size=(128, 416), split="test", seed=4)
    for i in range(len(a)):
        sa, sb = a[i], b[i]
        assert torch.equal(sa["dT"], sb["dT"]) and torch.equal(sa["dT"], a[i]["dT"])
        assert not torch.equal(sa["dT"], c[i]["dT"])
        params = perturbation_parameters_of(sa["dT"][None])[0]
        torch.testing.assert_close(params, torch.from_numpy(a.perturbation_parameters(i)), atol=1e-12, rtol=0)
        assert params[:3].abs().max() <= 0.10 and params[3:].abs().max() <= 5.0
        torch.testing.assert_close(sa["T_init"] @ sa["dT"], sa["T_gt"], atol=1e-12, rtol=0)


def test_test_perturbations_do_not_depend_on_workers():
    ds = CalibrationDataset(TinySource(6), image_size=(128, 416), split="test", seed=9, max_points=800)

    def collect(workers):
        loader = torch.utils.data.DataLoader(
            ds, batch_size=2, num_workers=workers, collate_fn=collate_calibration
        )
        return [(b["dT"], b["points"]) for b in loader]

    for (dT0, p0), (dT2, p2) in zip(collect(0), collect(2)):
        assert torch.equal(dT0, dT2) and torch.equal(p0, p2)


def test_train_perturbations_are_fresh_on_every_access():
    ds = CalibrationDataset(TinySource(), image_size=(128, 416), split="train")
    assert not torch.equal(ds[0]["dT"], ds[0]["dT"])


def test_perturbation_csv_round_trip(tmp_path):
    src = TinySource()
    exporter = CalibrationDataset(src, image_size=(128, 416), split="test", seed=11)
    path = exporter.export_perturbations(tmp_path / "perturbations.csv")
    importer = CalibrationDataset(src, image_size=(128, 416), split="test", seed=0, perturbations_csv=path)
    for i in range(len(src)):
        assert torch.equal(exporter[i]["dT"], importer[i]["dT"])  # repr() keeps every bit
    # a CSV that lacks frames or columns is refused with its path in the message
    lines = path.read_text().splitlines()
    (tmp_path / "short.csv").write_text("\n".join(lines[:2]) + "\n")
    with pytest.raises(DataError, match=r"short\.csv: no perturbation for 3 frame"):
        CalibrationDataset(src, image_size=(128, 416), split="test", perturbations_csv=tmp_path / "short.csv")
    (tmp_path / "cols.csv").write_text("frame_id,tx_m\ntiny/000,0.1\n")
    with pytest.raises(DataError, match=r"cols\.csv: missing column"):
        CalibrationDataset(src, image_size=(128, 416), split="test", perturbations_csv=tmp_path / "cols.csv")


def test_points_are_cropped_to_the_view_and_capped():
    ds = CalibrationDataset(TinySource(), image_size=(128, 416), split="test", max_points=700)
    s = ds[1]
    assert s["points"].shape == (700, 3) and s["point_mask"].all()
    assert torch.equal(s["points"], ds[1]["points"])  # fixed subset in the test split
    full = CalibrationDataset(TinySource(), image_size=(128, 416), split="test")[1]
    assert 700 < full["points"].shape[0] < 5000  # points far outside the view were dropped
    assert s["image"].shape == (3, 128, 416) and 0.0 <= s["image"].min() and s["image"].max() <= 1.0


def test_collate_pads_with_a_false_mask():
    ds = CalibrationDataset(TinySource(), image_size=(128, 416), split="test")
    samples = [ds[0], ds[1]]
    batch = collate_calibration(samples)
    n0, n1 = (s["points"].shape[0] for s in samples)
    assert batch["points"].shape == (2, max(n0, n1), 3)
    assert batch["point_mask"].sum(1).tolist() == [n0, n1]
    short = int(np.argmin([n0, n1]))
    assert (batch["points"][short, min(n0, n1) :] == 0).all()
    assert batch["frame_id"] == ["tiny/000", "tiny/001"] and batch["K"].shape == (2, 3, 3)


def test_frames_without_points_in_view():
    src = TinySource(4, empty={2})
    with pytest.raises(DataError, match=r"tiny/002: fewer than 500 LiDAR points"):
        CalibrationDataset(src, image_size=(128, 416), split="test")[2]
    assert CalibrationDataset(src, image_size=(128, 416), split="train")[2]["frame_id"] == "tiny/003"


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match=r"image_size must be positive and divisible by 8, got \(100, 416\)"):
        CalibrationDataset(TinySource(), image_size=(100, 416))
    with pytest.raises(ValueError, match="split must be"):
        CalibrationDataset(TinySource(), split="val")
    with pytest.raises(ValueError, match="ranges must be >= 0"):
        CalibrationDataset(TinySource(), max_rotation_deg=-1)


def test_unreadable_training_frames_are_skipped_but_test_frames_raise():
    class Broken(TinySource):
        def __getitem__(self, i):
            if i == 1:
                raise DataError(f"/data/velodyne/{i:06d}.bin", "size 17 bytes is not a multiple of 16")
            return super().__getitem__(i)

    assert CalibrationDataset(Broken(), image_size=(128, 416), split="train")[1]["frame_id"] == "tiny/002"
    with pytest.raises(DataError, match=r"000001\.bin: size 17 bytes"):
        CalibrationDataset(Broken(), image_size=(128, 416), split="test")[1]
