"""The network and the pose layer: plain ``nn.Module``s, testable without a Trainer.

``extractor`` (encoders) -> ``corr`` (correlation pyramid) -> ``update`` (GRU and heads)
-> ``upsample`` (convex upsampling) -> ``dxqnet`` (the composition); ``gate`` turns the
per-point uncertainty into weights, ``gauss_newton`` (with ``pose_problem``, ``pose_jacobian`` and
``pose_diagnostics``) and ``pnp_ransac`` turn the flow into a pose; ``calibrator``
(:class:`DXQCalibrator`) runs them all, from an image and a scan to an extrinsic, with its
``calibrator_settings``, ``calibration_result`` and ``flip_averaging``;
``config`` (:class:`NetworkConfig`, :class:`PoseLayerConfig`) holds the settings that build them.
"""

from dxq_lightning.model.corr import (
    CORR_MODES,
    AllPairsCorrelation,
    OnDemandCorrelation,
    build_correlation,
)
from dxq_lightning.model.dxqnet import (
    DEPTH_SCALE,
    LOG_SIGMA_MAX,
    SIZES,
    DXQNet,
    NetworkSize,
    count_parameters,
    resolve_size,
)
from dxq_lightning.model.extractor import FEATURE_STRIDE, Encoder
from dxq_lightning.model.update import UpdateBlock
from dxq_lightning.model.upsample import convex_upsample

__all__ = [
    "CORR_MODES",
    "DEPTH_SCALE",
    "FEATURE_STRIDE",
    "LOG_SIGMA_MAX",
    "SIZES",
    "AllPairsCorrelation",
    "CalibrationResult",
    "CalibratorSettings",
    "DXQCalibrator",
    "DXQNet",
    "Encoder",
    "GaussNewtonPose",
    "NetworkConfig",
    "NetworkSize",
    "OnDemandCorrelation",
    "PoseLayerConfig",
    "UpdateBlock",
    "build_correlation",
    "convex_upsample",
    "count_parameters",
    "fuse_flows",
    "mirrored_flow",
    "resolve_size",
    "solve_pnp_ransac",
    "weights_from_uncertainty",
]

from dxq_lightning.model.gate import weights_from_uncertainty
from dxq_lightning.model.gauss_newton import GaussNewtonPose
from dxq_lightning.model.pnp_ransac import solve_pnp_ransac
from dxq_lightning.model.config import NetworkConfig, PoseLayerConfig
from dxq_lightning.model.calibrator import CalibrationResult, CalibratorSettings, DXQCalibrator, fuse_flows, mirrored_flow
