"""Frame sources and the training dataset.

Every reader (:class:`KittiOdometry`, :class:`KittiObject`, :class:`KittiRaw`,
:class:`Kitti360`, :class:`RigFolder`, :class:`SyntheticScenes`) is a sequence of
:class:`Frame`s; :class:`CalibrationDataset` turns frames into perturbed training samples.
Bad input raises :class:`DataError`.

The names are loaded on first use, so that ``import dxq_lightning.data.errors`` (which the
``dxq`` command and every reader import) does not pull in torch and OpenCV. The Lightning
datamodule lives in ``dxq_lightning.data.datamodule`` and is not exported here: reading data
stays free of Lightning.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from dxq_lightning import lazy_exports

if TYPE_CHECKING:
    from dxq_lightning.data.dataset import CalibrationDataset
    from dxq_lightning.data.errors import DataError
    from dxq_lightning.data.folder import RigFolder
    from dxq_lightning.data.frame import Frame
    from dxq_lightning.data.kitti import KittiObject, KittiOdometry, KittiRaw
    from dxq_lightning.data.kitti360 import Kitti360
    from dxq_lightning.data.synthetic import SyntheticScenes

_HOMES = {
    "CalibrationDataset": "dxq_lightning.data.dataset",
    "DataError": "dxq_lightning.data.errors",
    "Frame": "dxq_lightning.data.frame",
    "Kitti360": "dxq_lightning.data.kitti360",
    "KittiObject": "dxq_lightning.data.kitti",
    "KittiOdometry": "dxq_lightning.data.kitti",
    "KittiRaw": "dxq_lightning.data.kitti",
    "RigFolder": "dxq_lightning.data.folder",
    "SyntheticScenes": "dxq_lightning.data.synthetic",
}
"""Exported name -> the module that defines it."""

__all__ = sorted(_HOMES)


__getattr__, __dir__ = lazy_exports(__name__, _HOMES)
