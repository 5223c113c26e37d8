"""Config blocks -> readers: subsets, repeats, concatenation and fail-fast checks."""

import pytest

from dxq_lightning.data.datamodule import DXQDataModule
from dxq_lightning.data.sources import (
    ConcatFrames,
    RepeatFrames,
    SourceConfig,
    SubsetFrames,
    build_sources,
    check_source_config,
)
from dxq_lightning.data.synthetic import SyntheticScenes


def _scenes(n, seed):
    return SyntheticScenes(n, seed=seed, image_size=(64, 208), scan="fov")


def test_subset_repeat_and_concat_keep_frames_and_ids():
    a, b = _scenes(5, 1), _scenes(3, 2)
    sub = SubsetFrames(a, 1, None, 2)
    assert sub.frame_ids == [a.frame_ids[1], a.frame_ids[3]]
    assert sub[1].points.tobytes() == a[3].points.tobytes()
    rep = RepeatFrames(b, 2)
    assert len(rep) == 6 and rep.frame_ids[:3] == [
        f"{b.frame_ids[0]}#0",
        f"{b.frame_ids[0]}#1",
        f"{b.frame_ids[1]}#0",
    ]
    assert rep[3].frame_id == f"{b.frame_ids[1]}#1" and rep[3].image.tobytes() == b[1].image.tobytes()
    cat = ConcatFrames([sub, rep])
    assert len(cat) == 8 and cat.frame_ids == sub.frame_ids + rep.frame_ids
    assert cat[2].frame_id == rep.frame_ids[0]
    with pytest.raises(IndexError):
        cat[8]


def test_repeated_frames_get_different_fixed_perturbations():
    dm = DXQDataModule(
        test=[SourceConfig(kind="synthetic", num_frames=2, seed=4, render_size=[64, 208], repeat=3)],
        image_size=(64, 208),
        num_workers=0,
    )
    ds = dm.dataset("test")
    dTs = [ds[i]["dT"] for i in range(3)]
    assert ds[0]["frame_id"].endswith("#0") and ds[2]["frame_id"].endswith("#2")
    assert not any((dTs[i] == dTs[j]).all() for i in range(3) for j in range(i + 1, 3))


def test_list_of_sources_is_read_as_one(data_root):
    cfgs = [
        SourceConfig(
            kind="kitti_raw",
            root=str(data_root / "kitti_raw"),
            date="2011_09_26",
            sequences=["unknown"],
            stop=2,
        ),
        SourceConfig(
            kind="kitti360",
            root=str(data_root / "kitti360"),
            sequences=["2013_05_28_drive_unknown_sync"],
            stop=1,
        ),
    ]
    source = build_sources(cfgs)
    assert len(source) == 3 and source.frame_ids[-1] == "2013_05_28_drive_unknown_sync/0000003000"
    assert source[2].camera == "image_00"


@pytest.mark.parametrize(
    ("cfg", "message"),
    [
        (SourceConfig(kind="kitti_object"), r"data\.train\.root: required"),
        (
            SourceConfig(kind="kitti_object", root="/no/such/dir"),
            r"data\.train\.root: dataset folder does not exist",
        ),
        (SourceConfig(kind="kitti_odometry", root="."), r"data\.train\.sequences"),
        (SourceConfig(kind="kitti_raw", root=".", sequences=["0001"]), r"needs 'date'"),
        (SourceConfig(kind="synthetic", num_frames=0), r"num_frames: must be >= 1"),
        (SourceConfig(kind="synthetic", repeat=0), r"repeat: must be >= 1"),
        (SourceConfig(kind="synthetic", workers=0), r"data\.train\.workers: must be >= 1"),
        (
            SourceConfig(kind="synthetic", rig_rotation_deg=12.0),
            r"data\.train\.rig_rotation_deg: must be within",
        ),
    ],
)
def test_bad_source_configs_name_the_key(cfg, message):
    with pytest.raises(ValueError, match=message):
        check_source_config(cfg, "data.train")


def test_datamodule_root_fills_sources_without_their_own(data_root):
    dm = DXQDataModule(
        root=str(data_root / "kitti_object"),
        test=SourceConfig(kind="kitti_object", split="testing"),
        image_size=(64, 208),
    )
    assert dm.configs["test"][0].root == str(data_root / "kitti_object")
    assert len(dm.dataset("test")) == 1
    with pytest.raises(ValueError, match=r"data\.image_size"):
        DXQDataModule(image_size=(60, 208))
    with pytest.raises(ValueError, match=r"data\.predict: no source"):
        dm.dataset("predict")
