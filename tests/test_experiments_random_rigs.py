"""`experiments/random_rigs.py`: the pose layer's options reach the calibration it runs; the rig parts it
draws; its view depth."""

from __future__ import annotations

import pytest
from cli_helpers import EXPERIMENTS, load_experiment

from dxq_lightning.data.synthetic import SyntheticScenes

CKPT = EXPERIMENTS.parent / "checkpoints" / "dxq_small_anyrig.ckpt"


@pytest.mark.skipif(not CKPT.is_file(), reason="the shipped random-rig checkpoint is not in this checkout")
def test_a_huge_prior_keeps_the_start_and_the_options_change_the_result():
    rigs = load_experiment("random_rigs")
    scenes = SyntheticScenes(2, seed=5, scan="fov", rig="random", pixel_budget=128 * 416, rig_rotation_deg=3.0)
    start, shipped, _, depth = rigs.evaluate(CKPT, scenes, None, 2, 1)
    held_start, held, _, _ = rigs.evaluate(CKPT, scenes, None, 2, 1, prior_strength=1e8, huber_delta=0)
    assert all(1.0 < depth[i] < 80.0 for i in start)  # metres: a street seen from a car
    assert held_start == start  # the same samples and starts
    for i in start:
        assert held[i][0] == pytest.approx(start[i][0], abs=0.05)  # cm: the prior holds the start
        assert held[i][1] == pytest.approx(start[i][1], abs=0.01)  # deg
        assert abs(shipped[i][1] - start[i][1]) > 0.5  # the checkpoint's own prior lets the rotation move


@pytest.mark.skipif(not CKPT.is_file(), reason="the shipped random-rig checkpoint is not in this checkout")
def test_drawing_only_the_camera_keeps_the_kitti_like_lidar_and_mount(capsys):
    import torch

    rigs = load_experiment("random_rigs")
    threads = torch.get_num_threads()
    try:
        rigs.main(["--ckpt", str(CKPT), "--frames", "2", "--seed", "5", "--pixel-budget", str(64 * 208),
                   "--threads", "1", "--rounds", "1", "--rig-factors", "camera"])  # fmt: skip
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr().out
    assert "drawn: camera;" in out
    assert "\n| hdl64 | 2 |" in out and "\n| front | 2 |" in out  # the KITTI-like LiDAR, facing forward


def test_rig_factors_covers_every_subset_and_summarises_by_hand(monkeypatch):
    monkeypatch.syspath_prepend(str(EXPERIMENTS))
    factors = load_experiment("rig_factors")
    sets = factors.factor_sets()
    assert sets[0] == () and sets[-1] == ("camera", "lidar", "mount") and len(sets) == 8 == len(set(sets))
    start = {0: (10.0, 5.0), 1: (8.0, 4.0), 2: (6.0, 3.0)}
    final = {0: (4.0, 0.2), 1: (9.0, 0.4), 2: (2.0, 0.9)}  # frame 1's translation ends worse
    row = factors.summary_row("camera", start, final)
    assert row == "| camera | 3 | 8.00 | 5.00 | 4.00 | 4.00 | 0.50 | 0.40 | 33 % |"


def test_view_depth_is_the_median_depth_of_the_points_inside_the_image():
    import torch

    rigs = load_experiment("random_rigs")
    K = torch.tensor([[100.0, 0.0, 40.0], [0.0, 100.0, 20.0], [0.0, 0.0, 1.0]])
    # camera = LiDAR frame; in view: depths 4, 8, 20 m on the optical axis (u = 40, v = 20); out of view:
    # one at 2 m far to the side (u = 40 + 100 * 5 / 2 = 290 > W), one behind the camera, one masked out
    points = torch.tensor([[0.0, 0.0, 4.0], [0.0, 0.0, 8.0], [0.0, 0.0, 20.0], [5.0, 0.0, 2.0],
                           [0.0, 0.0, -3.0], [0.0, 0.0, 1.0]])  # fmt: skip
    batch = {
        "points": points[None], "point_mask": torch.tensor([[True] * 5 + [False]]), "K": K[None],
        "T_gt": torch.eye(4, dtype=torch.float64)[None], "image": torch.zeros(1, 3, 40, 80),
    }  # fmt: skip
    assert rigs.view_depths(batch).tolist() == pytest.approx([8.0])
    batch["point_mask"][:] = False
    assert torch.isnan(rigs.view_depths(batch)).all()
    assert [rigs.depth_group(d) for d in (5.9, 6.0, 9.9, 10.0, float("nan"))] == [
        "< 6 m", "6-10 m", "6-10 m", ">= 10 m", "none in view"
    ]  # fmt: skip
