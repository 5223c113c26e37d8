"""Procedural LiDAR-camera street scenes: the default dataset when no KITTI is at hand.

:class:`SyntheticScenes` is a Frame source like the KITTI readers; frames are ray-cast
on access from ``(seed, index)``. :func:`write_kitti_object` writes any Frame source to
disk in the KITTI object layout (``dxq make-synthetic`` on the command line).
"""

from dxq_lightning.data.synthetic.generator import SyntheticSample, SyntheticScenes, generate_sample
from dxq_lightning.data.synthetic.writer import write_kitti_object

__all__ = ["SyntheticSample", "SyntheticScenes", "generate_sample", "write_kitti_object"]
