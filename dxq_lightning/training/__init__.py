"""Training and evaluation: the Lightning layer over the inference pipeline.

``settings`` (:class:`LossConfig`, :class:`OptimConfig`) and ``losses`` (flow, feature-matching and
geodesic losses; :class:`DXQLoss`, what a training step minimises) -> ``module`` (:class:`DXQNetModule`,
the LightningModule wrapping :class:`~dxq_lightning.model.DXQCalibrator`) -> ``metrics`` /
``flow_metrics`` (the ``dxq test`` statistics) -> ``reports`` (the written test report) -> ``probes``
(:class:`DiagnosticProbes`: per-axis flow metrics and the training panel), ``callbacks`` (prediction
writer), ``curriculum`` (:class:`PerturbationSchedule`, easy to full perturbations), ``resume`` (exact
resume, fine-tuning), ``checkpoints`` (release; ``weight_dtypes``, the types it may store) and ``recipe``
(the training recipe's runner).

The names are loaded on first use, so that ``import dxq_lightning.training.losses`` (or the
metrics) does not pull in Lightning; :class:`DXQNetModule` and ``callbacks`` do.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from dxq_lightning import lazy_exports

if TYPE_CHECKING:
    from dxq_lightning.training.checkpoints import export_release_checkpoint
    from dxq_lightning.training.curriculum import PerturbationSchedule
    from dxq_lightning.training.flow_metrics import FlowAxisMetrics
    from dxq_lightning.training.losses import DXQLoss, feature_matching_loss, flow_loss, geodesic_loss
    from dxq_lightning.training.metrics import CalibrationMetrics, UncertaintyErrorCorrelation
    from dxq_lightning.training.module import DXQNetModule
    from dxq_lightning.training.probes import DiagnosticProbes
    from dxq_lightning.training.reports import TestReport
    from dxq_lightning.training.resume import collect_rng_states, load_network_weights, restore_rng_states
    from dxq_lightning.training.settings import LossConfig, OptimConfig, warmup_fraction

_HOMES = {
    "CalibrationMetrics": "dxq_lightning.training.metrics",
    "DXQLoss": "dxq_lightning.training.losses",
    "DXQNetModule": "dxq_lightning.training.module",
    "DiagnosticProbes": "dxq_lightning.training.probes",
    "LossConfig": "dxq_lightning.training.settings",
    "OptimConfig": "dxq_lightning.training.settings",
    "PerturbationSchedule": "dxq_lightning.training.curriculum",
    "FlowAxisMetrics": "dxq_lightning.training.flow_metrics",
    "TestReport": "dxq_lightning.training.reports",
    "UncertaintyErrorCorrelation": "dxq_lightning.training.metrics",
    "collect_rng_states": "dxq_lightning.training.resume",
    "export_release_checkpoint": "dxq_lightning.training.checkpoints",
    "feature_matching_loss": "dxq_lightning.training.losses",
    "flow_loss": "dxq_lightning.training.losses",
    "geodesic_loss": "dxq_lightning.training.losses",
    "load_network_weights": "dxq_lightning.training.resume",
    "restore_rng_states": "dxq_lightning.training.resume",
    "warmup_fraction": "dxq_lightning.training.settings",
}
"""Exported name -> the module that defines it."""

__all__ = sorted(_HOMES)


__getattr__, __dir__ = lazy_exports(__name__, _HOMES)
