"""The extrinsic files of ``dxq calibrate``: YAML, JSON and KITTI ``Tr:`` round trips, KITTI's own
calibration files against the project's readers, and bad files named in the error."""

import numpy as np
import pytest
import torch
import yaml

from dxq_lightning.calibration import kitti_tr_line, read_extrinsic, translation_and_rpy, write_extrinsic_yaml
from dxq_lightning.data.errors import DataError
from dxq_lightning.data.kitti import KittiObject, KittiOdometry, KittiRaw
from dxq_lightning.geometry import perturbation_from_parameters


def test_extrinsic_yaml_json_and_tr_round_trip(tmp_path):
    T = perturbation_from_parameters(
        torch.tensor([[0.1, -0.2, 0.3, 10.0, -20.0, 30.0]], dtype=torch.float64)
    )[0].numpy()
    t, rpy = translation_and_rpy(T)
    np.testing.assert_allclose(t, [0.1, -0.2, 0.3], atol=1e-15)
    np.testing.assert_allclose(rpy, [10.0, -20.0, 30.0], atol=1e-12)
    write_extrinsic_yaml(tmp_path / "e.yaml", T, {"note": "x"})
    np.testing.assert_array_equal(read_extrinsic(tmp_path / "e.yaml"), T)
    (tmp_path / "flat.json").write_text(str(T.reshape(-1).tolist()))
    np.testing.assert_allclose(read_extrinsic(tmp_path / "flat.json"), T, atol=1e-15)
    (tmp_path / "rows.yml").write_text(yaml.safe_dump({"T_cam_lidar": T[:3].tolist()}))
    np.testing.assert_allclose(read_extrinsic(tmp_path / "rows.yml"), T, atol=1e-15)
    (tmp_path / "tr.txt").write_text(kitti_tr_line(T) + "\n")
    np.testing.assert_allclose(read_extrinsic(tmp_path / "tr.txt"), T, atol=1e-12)


@pytest.mark.real_data
@pytest.mark.filterwarnings("ignore:.*unmatched stem")
def test_kitti_calibration_files_match_the_readers(data_root):
    """read_extrinsic with a camera gives exactly the T_cam_lidar of the project's KITTI readers."""
    raw = data_root / "kitti_raw" / "2011_09_26"
    T_raw = KittiRaw(data_root / "kitti_raw", "2011_09_26", "unknown", camera="image_02")[0].T_cam_lidar
    np.testing.assert_allclose(
        read_extrinsic(raw / "calib_velo_to_cam.txt", camera="image_02"), T_raw, atol=1e-6
    )
    obj = KittiObject(data_root / "kitti_object", "training")
    stem = obj.frame_ids[1].split("/")[1]
    T_obj = obj[1].T_cam_lidar
    calib = data_root / "kitti_object" / "training" / "calib" / f"{stem}.txt"
    np.testing.assert_allclose(read_extrinsic(calib, camera="image_2"), T_obj, atol=1e-6)
    odo = data_root / "kitti_odometry_from_raw"
    T_odo = KittiOdometry(odo, ["99"])[0].T_cam_lidar
    np.testing.assert_allclose(
        read_extrinsic(odo / "sequences" / "99" / "calib.txt", camera="image_2"), T_odo, atol=1e-6
    )
    # Without a camera: the reference camera 0 (no stereo offset), 6 cm from image_2 in x.
    T0 = read_extrinsic(calib)
    assert 0.04 < abs(T0[0, 3] - T_obj[0, 3]) < 0.08


def test_bad_extrinsic_files_name_the_file(tmp_path):
    cases = {
        "scaled.yaml": yaml.safe_dump((np.diag([1.0, 1.0, 2.0, 1.0])).tolist()),
        "short.json": "[1, 2, 3]",
        "broken.yaml": "T_cam_lidar: [[1, 2\n",
        "other.yaml": yaml.safe_dump({"K": [1, 2, 3]}),
        "calib.txt": "P2: 1 2 3\n",
        "prose.txt": "this is not a calibration file\n",
    }
    for name, text in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(DataError) as err:
            read_extrinsic(tmp_path / name)
        assert str(err.value).startswith(str(tmp_path / name)), name

