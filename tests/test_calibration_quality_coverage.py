"""``experiments/uncertainty_coverage.py --tiny``: three real ``calibrate()`` runs on synthetic rigs, scored.

The shipped model (one refinement round) and the direct method on 1-3 frames at 64 x 208. Checked
against the script's own rows: coverage is ``error <= half-width`` per axis, the summary's figures are
the rows' means, one frame is never ``ok`` and is widened to the start range, the plot is written.
"""

import csv
import math

import numpy as np
import pytest
from cli_helpers import EXPERIMENTS, load_experiment

from dxq_lightning.calibration.quality import QualitySettings

AXES = ("x_cm", "y_cm", "z_cm", "roll_deg", "pitch_deg", "yaw_deg")


@pytest.mark.skipif(not (EXPERIMENTS.parent / "checkpoints" / "dxq_small_synthetic.ckpt").is_file(),
                    reason="the shipped checkpoint is not in this checkout")  # fmt: skip
def test_tiny_coverage_run_scores_real_calibrations(tmp_path, monkeypatch):
    monkeypatch.setenv("DXQ_DATA_ROOT", str(tmp_path / "no_real_frames"))  # synthetic cases only
    coverage = load_experiment("uncertainty_coverage")
    figures = coverage.main(["--tiny", "--out", str(tmp_path / "cov")])
    with (tmp_path / "cov" / "cases.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["method"] for r in rows] == ["dxq", "mi", "dxq"] and [r["frames"] for r in rows] == ["1", "2", "3"]
    assert figures["errors"] == 0 and all(r["verdict"] in ("ok", "uncertain", "failed") for r in rows)
    bound = QualitySettings().bound
    for r in rows:
        u = np.array([float(r[f"u_{a}"]) for a in AXES])
        e = np.array([float(r[f"e_{a}"]) for a in AXES])
        assert [int(r[f"covered_{a}"]) for a in AXES] == (e <= u).astype(int).tolist()
    for r in rows:  # the evidence's pieces are in the row; the half-width is at least their root sum of squares
        pieces = {k.split("_")[1] for k in r if k.startswith("c_") and r[k] != ""}
        assert "starts" in pieces  # the start check is on by default
        if r["method"] == "dxq":
            rss = np.sqrt(sum(np.array([float(r[f"c_{p}_{a}"]) for a in AXES]) ** 2 for p in pieces))
            assert (np.array([float(r[f"u_{a}"]) for a in AXES]) >= rss - 2e-3).all()
    # the image check's ratios are those its verdict was drawn from (a check that ran on 2 or 3 frames)
    checked = rows[2]
    assert checked["method"] == "dxq" and float(checked["swap_rotation_ratio"]) >= 0
    single = rows[0]
    # one frame, one truth: the per-axis errors are those of one transform (more frames average their own)
    e = np.array([float(single[f"e_{a}"]) for a in AXES])
    assert float(single["E_t"]) == pytest.approx(math.sqrt((e[:3] ** 2).sum()), rel=1e-6)
    assert single["verdict"] != "ok" and "single_frame" in single["reasons"].split()
    assert all(float(single[f"u_{a}"]) >= b - 1e-9 for a, b in zip(AXES, bound))
    for a in AXES:
        assert figures["coverage"][a] == pytest.approx(np.mean([int(r[f"covered_{a}"]) for r in rows]))
    assert (tmp_path / "cov" / "reliability.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "cov" / "summary.md").read_text().startswith("`python experiments/uncertainty_coverage.py --tiny`")
    # a run again into the same folder runs none of the finished cases and keeps their rows
    monkeypatch.setattr(coverage, "run_case", lambda *a: pytest.fail("a finished case ran again"))
    again = coverage.main(["--tiny", "--out", str(tmp_path / "cov")])
    assert again["cases"] == 3 and again["coverage"] == pytest.approx(figures["coverage"])


def test_shards_partition_the_cases_of_a_seed():
    coverage = load_experiment("uncertainty_coverage")
    args = coverage.parse_args(["--cases", "40", "--seed", "4"])
    cases = coverage.draw_cases(args, real_available=True)
    shards = [coverage.shard_cases(cases, (k, 3)) for k in range(3)]
    keys = lambda cs: [coverage.case_key({"seed": 4, **c}) for c in cs]  # noqa: E731
    assert sorted(sum((keys(s) for s in shards), [])) == sorted(keys(cases)) and len(keys(cases)) == 40
    assert not set(keys(shards[0])) & set(keys(shards[1])) and coverage.shard_cases(cases, None) == cases
    with pytest.raises(SystemExit):
        coverage.parse_args(["--shard", "3", "3"])


def test_network_input_model_leaves_the_size_to_calibrate(tmp_path, monkeypatch):
    """``--network-input model``: no ``image_size`` reaches ``calibrate()`` (it then picks the checkpoint's
    training size, as ``dxq calibrate`` does); the default passes the quarter size for the real frames."""
    import types

    import dxq_lightning.calibration as calibration

    coverage = load_experiment("uncertainty_coverage")
    seen = []
    zero = {a: 0.0 for a in AXES}
    errors = {"E_t": 1.0, "E_r": 0.1, **{e: 0.0 for e in coverage.ERRORS}}

    def fake_calibrate(data, out, ckpt, method, warn, **options):
        seen.append(options)
        return types.SimpleNamespace(quality={"verdict": "uncertain", "reasons": [], "uncertainty_95": zero},
                                     summary={"final_errors": errors, "initial_errors": errors})  # fmt: skip

    monkeypatch.setattr(calibration, "calibrate", fake_calibrate)
    case = {"case": 0, "data": "kitti_raw", "rig": "real", "frames": 2, "method": "dxq", "perturb": [0.0] * 6}
    for mode in ("quarter", "model"):
        args = coverage.parse_args(["--network-input", mode, "--data-root", str(tmp_path)])
        row = coverage.run_case(case, args, tmp_path / "model.ckpt", tmp_path)
        assert row["verdict"] == "uncertain"
    assert seen[0]["image_size"] == coverage.REAL_SIZE and "image_size" not in seen[1]
    shipped = EXPERIMENTS.parent / "checkpoints" / "dxq_small_anyrig.ckpt"
    if shipped.is_file():  # the synthetic frames are rendered at the pixel budget the shipped model trained with
        import torch

        from dxq_lightning.calibration.estimate import training_pixel_budget

        checkpoint = torch.load(shipped, map_location="cpu", weights_only=True)
        assert training_pixel_budget(checkpoint, shipped) == coverage.MODEL_SIZE[0] * coverage.MODEL_SIZE[1]


def test_multi_frame_synthetic_cases_share_one_rig(tmp_path):
    """A case's frames are one rig (one K, one true extrinsic) unless ``--per-frame-rigs`` is given."""
    from dxq_lightning.data.kitti import KittiObject

    coverage = load_experiment("uncertainty_coverage")
    case = {"case": 0, "rig": "kitti", "rig_rotation_deg": 0.6, "frames": 2, "scene_seed": 906000}
    extrinsics = {}
    for shared in (True, False):
        folder = coverage.synthetic_folder(case, coverage.TINY_SIZE, tmp_path / str(shared), shared_rig=shared)
        frames = KittiObject(folder, "training")
        extrinsics[shared] = [frames[i].T_cam_lidar for i in range(2)]
    np.testing.assert_allclose(extrinsics[True][0], extrinsics[True][1], atol=1e-6)
    assert np.abs(extrinsics[False][0] - extrinsics[False][1]).max() > 1e-3
    assert coverage.parse_args(["--per-frame-rigs"]).per_frame_rigs and not coverage.parse_args([]).per_frame_rigs
