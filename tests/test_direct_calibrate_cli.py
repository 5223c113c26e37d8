"""``dxq calibrate --method mi`` / ``dxq+mi`` end to end, and their bad-input paths.

Synthetic frames of one rig (intensity tied to the albedo the camera sees) are written in the KITTI
object layout, so ``--perturb`` has the generator's extrinsic as the ground truth.
"""

import csv

import cv2
import lightning
import numpy as np
import pytest
import torch
import yaml

from dxq_lightning.cli.calibrate import calibrate_main
from dxq_lightning.calibration.visualize import BAR_HEIGHT
from dxq_lightning.calibration.direct import refine_extrinsic
from dxq_lightning.data.kitti import KittiObject
from dxq_lightning.data.synthetic import SyntheticScenes, write_kitti_object
from dxq_lightning.training.module import DXQNetModule

PERTURB = ["0.0", "0.0", "0.0", "1.5", "-1.0", "1.0"]


@pytest.fixture(scope="module")
def synthetic_root(tmp_path_factory):
    scenes = SyntheticScenes(3, seed=3, image_size=(188, 621), scan="fov", rig_rotation_deg=0.0)
    return write_kitti_object([scenes[i] for i in range(3)], tmp_path_factory.mktemp("synthetic")).parent


def argv(root, out, *extra):
    return ["--data", str(root), "--kind", "kitti_object", "--out", str(out), "--min-points", "200",
            "--no-progress", "--threads", "1", *extra]  # fmt: skip


def rows_of(out):
    with (out / "frames.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def test_mi_without_a_checkpoint_recovers_the_rotation(synthetic_root, tmp_path, capsys):
    out = tmp_path / "out"
    assert calibrate_main(argv(synthetic_root, out, "--perturb", *PERTURB, "--estimate", "rotation")) == 0
    doc = yaml.safe_load((out / "extrinsic.yaml").read_text())
    assert doc["errors"]["initial"]["E_r"] == pytest.approx(np.linalg.norm([1.5, 1.0, 1.0]), rel=1e-3)
    assert doc["errors"]["final"]["E_r"] < 0.5
    np.testing.assert_allclose(doc["translation_m"], doc["initial"]["translation_m"], atol=1e-12)  # kept
    direct = doc["direct_refinement"]
    assert direct["estimate"] == "rotation" and direct["frames"] == 3
    branches = direct["branches"]  # both branches' results recorded; a 1.5-degree start stays in range
    assert branches["edges"]["within_start_range"] and branches["gradients"]["within_start_range"]
    assert branches["chosen_because"] == "the best score"
    axes = direct["confidence"]["axes"]
    assert axes["tx"]["resolution"] is None and axes["yaw"]["resolution"] > 0
    rows = rows_of(out)
    assert [r["round"] for r in rows] == ["1"] * 3 and {r["status"] for r in rows} == {"inlier"}
    html = (out / "report.html").read_text()
    # no model: no sigma chart or text, the per-frame edge agreement instead
    assert "Direct refinement" in html and "figures/edge_agreement.png" in html
    assert "figures/quality.png" not in html and "sigma" not in html.lower()
    # before / after / ground-truth overlays at the frames' own size, the depth colour bar under them
    assert "figures/overlay_0.png" in html and "figures/overlay_2.png" in html and "figures/edges_0.png" in html
    assert "figures/uncertainty_0.png" not in html  # no network, no uncertainty figure
    panel = cv2.imread(str(out / "figures" / "overlay_0.png"))
    assert panel.shape[:2] == (3 * 188 + BAR_HEIGHT, 621)
    printed = capsys.readouterr().out
    assert "direct refinement resolution per axis (" in printed and "tx fixed" in printed


def test_dxq_then_mi_adds_a_direct_round_after_the_model(synthetic_root, tmp_path, capsys):
    torch.manual_seed(0)
    module = DXQNetModule.from_hparams(dict(size="small", iterations=2))  # untrained: this checks the plumbing
    ckpt = tmp_path / "untrained.ckpt"
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams),
                "pytorch-lightning_version": lightning.__version__}, ckpt)  # fmt: skip
    out = tmp_path / "out"
    extra = ("--ckpt", str(ckpt), "--method", "dxq+mi", "--image-size", "64", "256", "--perturb", *PERTURB,
             "--estimate", "rotation", "--image-check-frames", "0", "--start-check", "off", "--overlays", "1")  # fmt: skip
    assert calibrate_main(argv(synthetic_root, out, *extra)) == 0
    rows = rows_of(out)
    assert [r["round"] for r in rows] == ["1"] * 3 + ["2"] * 3
    doc = yaml.safe_load((out / "extrinsic.yaml").read_text())
    assert len(doc["rounds"]) == 2 and "direct_refinement" in doc
    # the direct round starts from the model's aggregate, and its result is the library's from there
    T_model = np.array(doc["rounds"][0]["T_cam_lidar"])
    np.testing.assert_allclose([float(r["start_tx_m"]) for r in rows if r["round"] == "2"], T_model[0, 3])
    frames = [KittiObject(synthetic_root, "training")[i] for i in range(3)]
    expected = refine_extrinsic(frames, T_model, estimate="rotation").T
    np.testing.assert_allclose(np.array(doc["T_cam_lidar"]), expected, atol=1e-9)
    assert "figures/overlay_0.png" in (out / "report.html").read_text()


def run_bad(args, capsys):
    code = calibrate_main(args)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("dxq calibrate: error: ")]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_dxq_without_a_checkpoint_is_a_one_line_error(synthetic_root, tmp_path, capsys):
    line = run_bad(argv(synthetic_root, tmp_path / "out", "--method", "dxq+mi"), capsys)
    assert "--method dxq+mi: needs --ckpt" in line


def test_bad_frames_are_skipped_and_all_bad_is_an_error(tmp_path, capsys):
    scenes = SyntheticScenes(3, seed=3, image_size=(94, 310), scan="fov", rig_rotation_deg=0.0)
    frames = [scenes[i] for i in range(3)]
    frames[1].image[:] = 90  # a constant image
    frames[2].points[:, 3] = 0  # no reflectivity
    root = write_kitti_object(frames, tmp_path / "data").parent
    out = tmp_path / "out"
    assert calibrate_main(argv(root, out, "--estimate", "rotation")) == 0
    err = capsys.readouterr().err
    assert "training/000001: the camera image is constant" in err
    assert "training/000002: every LiDAR intensity in view is 0" in err
    status = {r["frame_id"]: r["status"] for r in rows_of(out)}
    assert status == {"training/000000": "inlier", "training/000001": "skipped", "training/000002": "skipped"}

    bad = write_kitti_object(frames[1:], tmp_path / "bad").parent
    line = run_bad(argv(bad, tmp_path / "out2"), capsys)
    assert "no frame can be used by the direct method" in line and "constant" in line
