"""Calibration without a trained model: direct refinement of the extrinsic by mutual information.

``views`` (check a frame, grey pyramid, visible points near the view) -> ``objective`` (soft
joint histogram of LiDAR intensity and grey level over all frames, from ``histogram``, plus the
depth-edge contrast of ``edges`` or the gradient orientation of ``gradients``) -> ``refine``
(coarse-to-fine Powell search in two branches, their stages in ``schedule``; ``overlap`` keeps the
points compared fixed; ``arbiter`` picks a branch's result; ``wide_search`` searches the arbiter's score
around it; ``search_pass`` holds a stage's objective and its Powell search) -> ``curvature``
(per-axis confidence at the optimum). ``calibrate_round`` makes it a round of ``dxq calibrate``.
"""

from dxq_lightning.calibration.direct.arbiter import Arbitration
from dxq_lightning.calibration.direct.curvature import AxisConfidence, axis_confidence
from dxq_lightning.calibration.direct.histogram import (
    mutual_information,
    normalized_information_distance,
    soft_joint_histogram,
)
from dxq_lightning.calibration.direct.objective import JointObjective, correction_matrix
from dxq_lightning.calibration.direct.refine import (
    DEFAULT_SCHEDULE,
    Branch,
    DirectResult,
    Stage,
    refine_extrinsic,
    refine_views,
)
from dxq_lightning.calibration.direct.views import (
    DirectInputError,
    FrameView,
    prepare_view,
    visible_from_camera,
)

__all__ = [
    "DEFAULT_SCHEDULE",
    "Arbitration",
    "AxisConfidence",
    "Branch",
    "DirectInputError",
    "DirectResult",
    "FrameView",
    "JointObjective",
    "Stage",
    "axis_confidence",
    "correction_matrix",
    "mutual_information",
    "normalized_information_distance",
    "prepare_view",
    "refine_extrinsic",
    "refine_views",
    "soft_joint_histogram",
    "visible_from_camera",
]
