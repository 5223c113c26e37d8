"""The package faces: what ``dxq_lightning.data`` exports, and which imports stay free of Lightning."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import dxq_lightning.data as data
from dxq_lightning.data import dataset, errors, folder, frame, kitti, kitti360, synthetic

FACE = {
    "CalibrationDataset": dataset.CalibrationDataset,
    "DataError": errors.DataError,
    "Frame": frame.Frame,
    "Kitti360": kitti360.Kitti360,
    "KittiObject": kitti.KittiObject,
    "KittiOdometry": kitti.KittiOdometry,
    "KittiRaw": kitti.KittiRaw,
    "RigFolder": folder.RigFolder,
    "SyntheticScenes": synthetic.SyntheticScenes,
}


def test_face_exports_the_classes_of_their_modules():
    assert sorted(data.__all__) == sorted(FACE)
    for name, cls in FACE.items():
        assert getattr(data, name) is cls, name


def test_face_classes_work_together(tmp_path):
    scenes = data.SyntheticScenes(2, seed=3, image_size=(32, 96), scan="fov", shadows=False)
    frame0 = scenes[0]
    assert isinstance(frame0, data.Frame)
    samples = data.CalibrationDataset(scenes, image_size=(32, 96), seed=0, min_points=1)
    assert samples[1]["image"].shape[-2:] == (32, 96)
    with pytest.raises(data.DataError, match="rig folder"):
        data.RigFolder(tmp_path / "missing")
    with pytest.raises(data.DataError):
        data.KittiRaw(tmp_path, date="2011_09_26", drive=1)
    assert np.isfinite(frame0.points).all()


def _imports(statement: str, package: str) -> bool:
    """Whether ``statement``, run in a fresh interpreter, imports ``package``."""
    loaded = f"any(m == {package!r} or m.startswith({package!r} + '.') for m in sys.modules)"
    code = f"import sys; {statement}; print({loaded})"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return out.stdout.strip() == "True"


def test_the_face_loads_its_names_on_first_use():
    assert not _imports("import dxq_lightning.data.errors", "torch")  # what `dxq` imports at start
    assert not _imports("from dxq_lightning.data import DataError, Frame", "torch")
    assert _imports("from dxq_lightning.data import CalibrationDataset", "torch")
    assert set(data.__all__) <= set(dir(data))
    with pytest.raises(AttributeError, match="no attribute 'KittiTracking'"):
        data.KittiTracking  # noqa: B018


FACES = [
    "from dxq_lightning.data import *",  # every exported reader, loaded
    "import dxq_lightning.model",
    "import dxq_lightning.calibration",
    "import dxq_lightning.baselines.alignment",
]


@pytest.mark.parametrize("statement", FACES)
def test_library_faces_do_not_import_lightning(statement):
    assert not _imports(statement, "lightning")


def test_the_datamodule_is_the_lightning_side():
    # the check above can fail: the datamodule does pull Lightning in
    assert _imports("import dxq_lightning.data.datamodule", "lightning")
