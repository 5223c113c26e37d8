"""Batched, differentiable geometry for LiDAR-camera calibration.

Everything here is a pure function on batched tensors (Kornia's habit): it works on
any device and dtype, keeps autograd intact, and imports nothing else of ours.
:mod:`~dxq_lightning.geometry.numpy_projection` mirrors the projection in NumPy for the
CPU-only callers (the direct method, the alignment baselines).
"""

from dxq_lightning.geometry.errors import ERROR_KEYS, calibration_error, geodesic_angle
from dxq_lightning.geometry.perturbation import (
    AxisRange,
    axis_ranges,
    perturbation_from_parameters,
    sample_perturbation,
    scale_unit_parameters,
)
from dxq_lightning.geometry.projection import MIN_DEPTH, project_points, project_rows, transform_points
from dxq_lightning.geometry.rasterize import (
    CalibrationTargets,
    frame_intensity_cdf,
    gather_pixels,
    lidar_input,
    pixel_indices,
    render_calibration_targets,
)
from dxq_lightning.geometry.se3 import (
    euler_to_matrix,
    inverse_transform,
    make_transform,
    matrix_to_euler,
    se3_exp,
    se3_log,
)

__all__ = [
    "ERROR_KEYS",
    "MIN_DEPTH",
    "CalibrationTargets",
    "calibration_error",
    "euler_to_matrix",
    "frame_intensity_cdf",
    "gather_pixels",
    "geodesic_angle",
    "inverse_transform",
    "lidar_input",
    "make_transform",
    "matrix_to_euler",
    "AxisRange",
    "axis_ranges",
    "perturbation_from_parameters",
    "pixel_indices",
    "project_points",
    "project_rows",
    "render_calibration_targets",
    "sample_perturbation",
    "scale_unit_parameters",
    "se3_exp",
    "se3_log",
    "transform_points",
]
