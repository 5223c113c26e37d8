"""Randomized rigs: LiDAR patterns against their data sheets, drawn cameras and mounts against
the documented ranges (measured from K and T, not from the draw's own numbers), camera-view scans
against full scans for cameras facing every way, whole images at their own aspect, and batches of
one size."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import RandomSampler, SequentialSampler

from dxq_lightning.baselines.alignment import project_lidar
from dxq_lightning.data.buckets import SizeBucketBatchSampler
from dxq_lightning.data.dataset import CalibrationDataset
from dxq_lightning.data.frame import Frame
from dxq_lightning.data.sizing import frame_image_size, network_image_size, png_size
from dxq_lightning.data.synthetic import SyntheticScenes, generate_sample
from dxq_lightning.data.synthetic.lidar_models import HDL64E, LIDAR_MODELS
from dxq_lightning.data.synthetic.random_rig import ASPECTS, draw_rig

BUDGET = 64 * 208  # small images keep the casting fast


def _rigs(n: int, seed: int = 0, budget: int = 256 * 832):
    rng = np.random.default_rng(seed)
    return [draw_rig(rng, budget) for _ in range(n)]


# ---------------------------------------------------------------- LiDAR models


@pytest.mark.parametrize(
    ("name", "beams", "top", "bottom"),
    [
        ("vlp16", 16, 15.0, -15.0),
        ("hdl32", 32, 10.67, -30.67),
        ("vlp32c", 32, 15.0, -25.0),
        ("hdl64", 64, 2.0, -24.9),
        ("pandar64", 64, 15.0, -25.0),
        ("os1_64", 64, 22.5, -22.5),
        ("os1_128", 128, 22.5, -22.5),
    ],
)
def test_lidar_patterns_match_their_data_sheets(name, beams, top, bottom):
    model = LIDAR_MODELS[name]
    el = np.degrees(model.elevations)
    assert model.beams == beams
    assert el[0] == pytest.approx(top, abs=0.1) and el[-1] == pytest.approx(bottom, abs=0.1)
    assert np.all(np.diff(el) < 0)  # from the top beam down
    assert np.all((model.azimuth_offsets >= 0) & (model.azimuth_offsets < 2 * math.pi / model.azimuth_steps))


def test_dense_patterns_are_denser_near_the_horizon():
    for name in ("vlp32c", "pandar64"):
        spacing = -np.diff(np.degrees(LIDAR_MODELS[name].elevations))
        mid = np.degrees(LIDAR_MODELS[name].elevations[1:])
        assert spacing[np.abs(mid) < 1.5].max() < 0.5 * spacing[np.abs(mid) > 8].min()
    uniform = -np.diff(np.degrees(LIDAR_MODELS["os1_64"].elevations))
    assert uniform.std() < 0.05


def test_the_kitti_lidar_is_the_historical_hdl64e():
    nominal = np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.87, -24.9, 32)])
    assert np.abs(np.degrees(HDL64E.elevations) - nominal).max() < 0.1
    assert HDL64E.azimuth_steps == 2083 and HDL64E.max_range == 120.0


# ---------------------------------------------------------------- drawn rigs


def _optical_axis_in_lidar(T: np.ndarray) -> np.ndarray:
    return T[:3, :3].T @ np.array([0.0, 0.0, 1.0])


def test_drawn_cameras_cover_the_documented_ranges():
    rigs = _rigs(400)
    hfov, aspects, cx_off, cy_off = [], [], [], []
    for rig in rigs:
        H, W = rig.image_size
        K = rig.K
        assert H % 8 == 0 and W % 8 == 0
        hfov.append(math.degrees(2 * math.atan(W / 2 / K[0, 0])))
        aspects.append(W / H)
        cx_off.append((K[0, 2] - (W - 1) / 2) / W)
        cy_off.append((K[1, 2] - (H - 1) / 2) / H)
        assert abs(K[1, 1] / K[0, 0] - 1) < 0.01
    hfov = np.array(hfov)
    assert hfov.min() > 39.5 and hfov.max() < 120.5
    assert hfov.min() < 50 and hfov.max() > 110  # the whole range is drawn
    nearest = np.array([min(ASPECTS, key=lambda a: abs(a - x)) for x in aspects])
    assert np.all(np.abs(np.array(aspects) / nearest - 1) < 0.05)  # within rounding to 8 px
    assert len(set(nearest.round(3))) == len(ASPECTS)
    assert np.abs(cx_off).max() <= 0.061 and np.abs(cy_off).max() <= 0.081
    assert np.abs(cx_off).max() > 0.03  # off centre, not only jittered
    pixels = np.array([r.image_size[0] * r.image_size[1] for r in rigs])
    assert np.all(np.abs(pixels / (256 * 832) - 1) < 0.06)


def test_drawn_mounts_cover_the_documented_ranges():
    rigs = _rigs(400, seed=1)
    facings = {"front": 0, "left": 0, "right": 0, "back": 0}
    levers, names = [], set()
    for rig in rigs:
        centre = -rig.T_cam_lidar[:3, :3].T @ rig.T_cam_lidar[:3, 3]  # camera centre in the LiDAR frame
        levers.append(np.linalg.norm(centre))
        assert centre[2] <= 0.1 + 1e-9  # never far above the LiDAR
        assert rig.lidar_height + centre[2] >= 0.8 - 1e-9  # nor close to the road
        assert 1.2 <= rig.lidar_height <= 2.2
        axis = _optical_axis_in_lidar(rig.T_cam_lidar)
        yaw = math.degrees(math.atan2(axis[1], axis[0]))
        expected = {"front": 0.0, "left": 90.0, "right": -90.0, "back": 180.0}[rig.facing]
        assert abs((yaw - expected + 180) % 360 - 180) < 25  # 12 deg of yaw, plus the rig's own spread
        # tilt within [-6, 15] deg, plus the rig's own spread (2.5 x 3 deg at most)
        assert -math.sin(math.radians(22.5)) < axis[2] < math.sin(math.radians(13.5))
        facings[rig.facing] += 1
        names.add(rig.lidar.name)
    levers = np.array(levers)
    assert levers.min() >= 0.1 - 1e-6 and levers.max() <= 2.0 + 1e-6
    assert np.quantile(levers, 0.1) < 0.2 and np.quantile(levers, 0.9) > 1.0
    assert names == set(LIDAR_MODELS)
    assert facings["front"] > facings["back"] > 0 and facings["left"] > 0 and facings["right"] > 0


def test_extrinsics_are_rigid():
    for rig in _rigs(50, seed=2):
        R = rig.T_cam_lidar[:3, :3]
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)


# ---------------------------------------------------------------- generated frames


def _index_facing(seed: int, facing: str) -> int:
    for i in range(200):
        stream = np.random.SeedSequence([seed, i]).spawn(4)[1]
        if draw_rig(np.random.default_rng(stream), BUDGET, 3.0).facing == facing:
            return i
    raise AssertionError(f"no {facing} rig in 200 draws")


@pytest.mark.parametrize("facing", ["back", "left"])
def test_camera_view_scan_keeps_every_point_of_the_full_scan_in_the_image(facing):
    index = _index_facing(7, facing)
    fov = generate_sample(7, index, scan="fov", rig="random", pixel_budget=BUDGET)
    full = generate_sample(7, index, scan="full", rig="random", pixel_budget=BUDGET)
    assert fov.rig.facing == facing and fov.frame.image.shape[:2] == fov.rig.image_size
    size = fov.rig.image_size
    inside = project_lidar(full.frame.points, full.frame.T_cam_lidar, full.frame.K, size)
    assert len(inside.index) > 200
    fov_rows = {p.tobytes() for p in fov.frame.points}
    assert all(full.frame.points[i].tobytes() in fov_rows for i in inside.index)
    assert len(fov.frame.points) < 0.6 * len(full.frame.points)  # and the scan was culled


def test_random_rig_frames_are_deterministic_and_sized_as_announced():
    scenes = SyntheticScenes(3, seed=11, scan="fov", rig="random", pixel_budget=BUDGET)
    for i in range(3):
        a, b = scenes[i], scenes[i]
        assert a.image.tobytes() == b.image.tobytes() and a.points.tobytes() == b.points.tobytes()
        assert a.image.shape[:2] == scenes.image_size_of(i) == frame_image_size(scenes, i)
        drawn, rendered = scenes.rig_of(i), scenes.sample(i).rig
        assert drawn.family == rendered.family and np.array_equal(drawn.T_cam_lidar, a.T_cam_lidar)
    assert SyntheticScenes(1).rig_of(0) is None
    with pytest.raises(ValueError, match="rig must be one of"):
        SyntheticScenes(1, rig="kitti360")


# ---------------------------------------------------------------- whole images at their aspect


@pytest.mark.parametrize(("h", "w"), [(900, 1600), (1080, 1920), (1200, 1920), (375, 1242), (376, 1408), (480, 640)])
def test_network_size_keeps_the_aspect_at_the_budget(h, w):
    H, W = network_image_size(h, w)
    assert H % 8 == 0 and W % 8 == 0
    assert abs((W / H) / (w / h) - 1) < 8 / min(H, W)  # within one 8-pixel cell
    assert abs(H * W / (256 * 832) - 1) < 0.06


def test_png_size_reads_the_header(tmp_path):
    path = tmp_path / "a.png"
    cv2.imwrite(str(path), np.zeros((37, 91, 3), np.uint8))
    assert png_size(path) == (37, 91)
    (tmp_path / "b.png").write_bytes(b"not a png at all, but long enough")
    assert png_size(tmp_path / "b.png") is None


def _frame(h: int, w: int) -> Frame:
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(4, 30, 4000), rng.uniform(-8, 8, 4000), rng.uniform(-1.5, 1.5, 4000)])
    pts = np.column_stack([pts, np.full(4000, 0.5)]).astype(np.float32)
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]
    f = w / 2 / math.tan(math.radians(35))
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    return Frame(image=rng.integers(0, 255, (h, w, 3), dtype=np.uint8), points=pts, K=K, T_cam_lidar=T,
                 frame_id=f"f{h}x{w}", camera="cam")


def test_a_budgeted_sample_keeps_every_row_of_a_16_9_camera():
    frame = _frame(900, 1600)
    fixed = CalibrationDataset([frame], image_size=(256, 832), split="test", min_points=10)
    whole = CalibrationDataset([frame], pixel_budget=256 * 832, split="test", min_points=10)
    H, W = whole.size_of(0)
    s_fixed, s_whole = fixed[0], whole[0]
    assert s_whole["image"].shape[-2:] == (H, W) == network_image_size(900, 1600)

    def rows_seen(K: np.ndarray, height: int) -> float:
        # the original image's rows that the network image spans, from K alone: v_net = s v + c
        s, c = K[1, 1] / frame.K[1, 1], K[1, 2] - K[1, 1] / frame.K[1, 1] * frame.K[1, 2]
        return (height - 1 - c) / s - (0 - c) / s + 1 / s

    assert rows_seen(s_whole["K"].numpy(), H) > 0.98 * 900
    assert rows_seen(s_fixed["K"].numpy(), 256) < 0.6 * 900  # the fixed crop drops about half the rows


def test_batches_hold_one_size_and_every_index_once():
    sizes = [(256, 832), (344, 608), (256, 832), (400, 536), (344, 608)] * 7
    for order in (SequentialSampler(range(len(sizes))), RandomSampler(range(len(sizes)))):
        batches = list(SizeBucketBatchSampler(order, 4, drop_last=False, sizes=sizes))
        assert sorted(i for b in batches for i in b) == list(range(len(sizes)))
        assert all(len({sizes[i] for i in b}) == 1 and 1 <= len(b) <= 4 for b in batches)
        assert len(batches) == len(SizeBucketBatchSampler(order, 4, False, sizes))
    dropped = SizeBucketBatchSampler(SequentialSampler(range(len(sizes))), 4, True, sizes)
    assert all(len(b) == 4 for b in dropped) and len(list(dropped)) == len(dropped) == 7


def test_the_data_module_batches_random_rigs_by_size(tmp_path):
    from dxq_lightning.data.datamodule import DXQDataModule
    from dxq_lightning.data.sources import SourceConfig

    cfg = SourceConfig(kind="synthetic", num_frames=6, seed=3, rig="random", pixel_budget=BUDGET)
    dm = DXQDataModule(train=cfg, val=cfg, pixel_budget=BUDGET, batch_size=4, num_workers=0)
    dm.setup("fit")
    seen = 0
    for batch in dm.val_dataloader():
        H, W = batch["image"].shape[-2:]
        assert H * W == pytest.approx(BUDGET, rel=0.1)
        assert torch.all(batch["K"][:, 0, 2] < W) and torch.all(batch["K"][:, 1, 2] < H)
        seen += len(batch["frame_id"])
    assert seen == 6
    with pytest.raises(ValueError, match="data.pixel_budget"):
        DXQDataModule(train=cfg, pixel_budget=10)


def test_calibrate_runs_a_budget_model_at_the_rigs_own_aspect(tmp_path):
    from types import SimpleNamespace

    from dxq_lightning.calibration.methods import network_image_size as calibrate_size

    frames = [_frame(900, 1600)]
    args = SimpleNamespace(image_size=None, ckpt=str(tmp_path / "m.ckpt"), data="rig")
    calibrator = SimpleNamespace(smallest_input=64)
    budget_model = {"datamodule_hyper_parameters": {"pixel_budget": 256 * 832, "image_size": [256, 832]}}
    fixed_model = {"datamodule_hyper_parameters": {"image_size": [256, 832]}}
    assert calibrate_size(args, calibrator, budget_model, frames, [0]) == network_image_size(900, 1600) == (344, 608)
    assert calibrate_size(args, calibrator, fixed_model, frames, [0]) == (256, 832)
    with pytest.raises(ValueError, match="pixel_budget"):
        calibrate_size(args, calibrator, {"datamodule_hyper_parameters": {"pixel_budget": "many"}}, frames, [0])


# ---------------------------------------------------------------- scene types


def test_scene_types_have_their_defining_structure():
    from dxq_lightning.data.synthetic.scene import KIND_BUILDING, KIND_CAR_BODY, KIND_HEDGE, KIND_METAL_BOX
    from dxq_lightning.data.synthetic.scene_types import generate_typed_scene

    for seed in range(3):
        highway = generate_typed_scene(np.random.default_rng(seed), ["highway"])
        boxes = highway.boxes[highway.kind[1 : 1 + len(highway.boxes)] == KIND_METAL_BOX]
        rails = boxes[boxes[:, 3] > 100]  # half-length over 100 m: a rail along the whole road
        assert len(rails) == 2 and np.all(np.abs(rails[:, 1]) > highway.road.left - 1e-9 - 3)
        assert (highway.road.left - highway.road.right) > 3 * 3.5
        parking = generate_typed_scene(np.random.default_rng(seed), ["parking"])
        assert np.sum(parking.kind == KIND_CAR_BODY) > 2 * np.sum(highway.kind == KIND_CAR_BODY) / 2
        assert len(parking.road.lines) == 0
        offroad = generate_typed_scene(np.random.default_rng(seed), ["offroad"])
        assert not np.any(offroad.kind == KIND_BUILDING) and len(offroad.road.lines) == 0
        assert offroad.road.left - offroad.road.right < 5
        suburb = generate_typed_scene(np.random.default_rng(seed), ["suburb"])
        hedges = suburb.boxes[suburb.kind[1 : 1 + len(suburb.boxes)] == KIND_HEDGE]
        assert np.any(hedges[:, 3] > 5)  # half-length over 5 m: a hedge row, not a front-garden hedge
        assert np.all(np.abs(hedges[:, 1]) > suburb.road.left - 1e-9)  # beside the road, never on it


def test_suburb_hedges_line_most_of_the_street_and_are_taller_than_front_garden_hedges():
    from dxq_lightning.data.synthetic.scene import KIND_HEDGE, X_AHEAD, X_BEHIND
    from dxq_lightning.data.synthetic.scene_types import generate_typed_scene
    from dxq_lightning.data.synthetic.street import generate_scene

    covered, heights, street_heights = [], [], []
    for seed in range(12):
        scene = generate_typed_scene(np.random.default_rng(seed), ["suburb"])
        boxes = scene.boxes[scene.kind[1 : 1 + len(scene.boxes)] == KIND_HEDGE]
        rows = boxes[boxes[:, 3] > 4.5]
        for side in (-1, 1):
            mine = rows[np.sign(rows[:, 1]) == side]
            if len(mine):
                covered.append(2 * mine[:, 3].sum() / (X_AHEAD - X_BEHIND))
                heights += list(2 * mine[:, 5])
        street = generate_scene(np.random.default_rng(seed))
        sb = street.boxes[street.kind[1 : 1 + len(street.boxes)] == KIND_HEDGE]
        street_heights += list(2 * sb[:, 5])
    assert np.median(covered) > 0.6  # a side with a hedge row is hedge for most of its length
    assert np.median(heights) > 2.0  # the street's front-garden hedges are at most 1.7 m tall
    assert street_heights and max(street_heights) <= 1.7 + 1e-9


def test_the_street_alone_is_the_historical_scene_and_types_are_drawn_uniformly():
    from dxq_lightning.data.synthetic.scene_types import SCENE_TYPES, check_scene_types, generate_typed_scene
    from dxq_lightning.data.synthetic.street import generate_scene

    a = generate_typed_scene(np.random.default_rng(5), ["street"])
    b = generate_scene(np.random.default_rng(5))
    assert np.array_equal(a.boxes, b.boxes) and np.array_equal(a.T_world_lidar, b.T_world_lidar)
    from dxq_lightning.data.synthetic.scene import KIND_HEDGE, KIND_METAL_BOX

    def kind_of(scene) -> str:  # recognised from the geometry alone
        kinds = scene.kind[1 : 1 + len(scene.boxes)]
        if np.any(scene.boxes[kinds == KIND_METAL_BOX][:, 3] > 100):
            return "highway"
        if np.any(scene.boxes[kinds == KIND_HEDGE][:, 3] > 7.0):  # garden hedges are at most 13.6 m long
            return "suburb"
        width = scene.road.left - scene.road.right
        if len(scene.road.lines) == 0 and width < 5:
            return "offroad"
        return "parking" if len(scene.road.lines) == 0 and width > 25 else "street"

    counts = {t: 0 for t in SCENE_TYPES}
    agree = 0
    for seed in range(80):
        drawn = SCENE_TYPES[int(np.random.default_rng(seed).integers(0, len(SCENE_TYPES)))]  # the first draw
        built = kind_of(generate_typed_scene(np.random.default_rng(seed), SCENE_TYPES))
        agree += built == drawn
        counts[built] += 1
    # a suburb whose sides both drew no hedge row (2 %) looks like a street
    assert agree >= 78 and all(n >= 5 for n in counts.values()), (agree, counts)
    with pytest.raises(ValueError, match="scene_types"):
        check_scene_types(["moon"])
    from dxq_lightning.data.sources import SourceConfig, check_source_config

    with pytest.raises(ValueError, match="data.train.scene_types"):
        check_source_config(SourceConfig(kind="synthetic", scene_types=["desert"]), "data.train")


def test_rig_factors_draw_one_kind_of_variation_and_keep_the_kitti_rig_for_the_rest():
    from dxq_lightning.data.synthetic.rig import KITTI_FOCAL, KITTI_WIDTH, kitti_extrinsic

    budget = 256 * 832
    nominal = kitti_extrinsic()
    for seed in range(12):
        full = draw_rig(np.random.default_rng(seed), budget)
        lidar_only = draw_rig(np.random.default_rng(seed), budget, factors=["lidar"])
        camera_only = draw_rig(np.random.default_rng(seed), budget, factors=["camera"])
        mount_and_camera = draw_rig(np.random.default_rng(seed), budget, factors=["mount", "camera"])
        assert lidar_only.lidar is full.lidar and camera_only.lidar is HDL64E
        np.testing.assert_array_equal(camera_only.K, full.K)
        np.testing.assert_array_equal(mount_and_camera.T_cam_lidar, full.T_cam_lidar)
        assert mount_and_camera.facing == full.facing and mount_and_camera.lidar_height == full.lidar_height
        # the KITTI-like camera: its field of view at the budget (focal within the 2 % variation), 3.3:1
        H, W = lidar_only.image_size
        assert W / H == pytest.approx(KITTI_WIDTH / 375, rel=0.03)
        assert lidar_only.K[0, 0] == pytest.approx(KITTI_FOCAL * W / KITTI_WIDTH, rel=0.021)
        # the KITTI-like mount: within 2.5 sd (3 deg each) per axis of the nominal rig, facing forward at 1.73 m
        dR = lidar_only.T_cam_lidar[:3, :3] @ nominal[:3, :3].T
        assert math.degrees(math.acos(np.clip((np.trace(dR) - 1) / 2, -1, 1))) < 3**0.5 * 7.5
        assert lidar_only.facing == "front" and lidar_only.lidar_height == 1.73
    with pytest.raises(ValueError, match="subset of"):
        draw_rig(np.random.default_rng(0), budget, factors=["lens"])
    with pytest.raises(ValueError, match="list of names"):
        SyntheticScenes(2, rig="random", rig_factors="camera")
    none = draw_rig(np.random.default_rng(0), budget, factors=[])
    assert none.lidar is HDL64E and none.facing == "front" and none.image_size == lidar_only.image_size


def test_rig_factors_reach_the_frames_and_the_default_keeps_the_set_key():
    scenes = SyntheticScenes(2, seed=3, scan="fov", rig="random", pixel_budget=BUDGET, rig_factors=["lidar"])
    assert "rig_factors=['lidar']" in repr(scenes)
    assert "rig_factors" not in repr(SyntheticScenes(2, seed=3, rig="random"))  # caches written before keep their key
    sample = scenes.sample(0)
    every = SyntheticScenes(2, seed=3, scan="fov", rig="random", pixel_budget=BUDGET)
    assert sample.rig.lidar is every.rig_of(0).lidar and sample.rig.facing == "front"
    assert sample.frame.image.shape[:2] == scenes.rig_of(0).image_size
    np.testing.assert_array_equal(sample.frame.K, scenes.rig_of(0).K)
