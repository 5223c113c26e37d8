"""How a :class:`~dxq_lightning.model.DXQCalibrator` turns correspondences into a pose: its inference settings."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from dxq_lightning.model.config import nested_hparams

__all__ = ["CalibratorSettings"]


@dataclass(frozen=True)
class CalibratorSettings:
    """How the correspondences become a pose (the inference settings of a checkpoint).

    Attributes:
        pose_solver: ``"gauss_newton"`` (weighted by the gate) or ``"epnp_ransac"`` (CFNet, unweighted).
        uncertainty: the training's uncertainty term; ``"none"`` means the network's sigma is
            untrained, so every visible point gets weight 1.
        gate_threshold: the gate on the normalised uncertainty (paper: 0.5).
        gate_normalisation: ``"rank"`` or ``"minmax"`` (:func:`~dxq_lightning.model.weights_from_uncertainty`).
        gate_per_axis: gate each flow component on its own sigma.
        inference_weighting: ``"gated"`` (the paper's hard gate) or ``"weighted"`` (``1 / sigma^2``,
            as in training).
        ransac_reprojection_px: EPnP-RANSAC inlier threshold in pixels.
        refinement_rounds: rounds; round ``k > 1`` re-renders through round ``k - 1``'s estimate.
        refinement_iterations: GRU iterations of rounds 2 and later (None: the network's own, as in
            round 1). A later round starts nearer the truth, so its flow is smaller and may need
            fewer iterations; each one is about a sixth of a small network's pass.
        flip_averaging: run the network a second time on the mirrored image and depth image (left
            to right) and fuse the two flows by their uncertainty
            (:mod:`~dxq_lightning.model.flip_averaging`); twice the network's cost (not in the paper).
    """

    pose_solver: Literal["gauss_newton", "epnp_ransac"] = "gauss_newton"
    uncertainty: Literal["laplace", "paper", "none"] = "laplace"
    gate_threshold: float = 0.5
    gate_normalisation: Literal["rank", "minmax"] = "rank"
    gate_per_axis: bool = False
    inference_weighting: Literal["gated", "weighted"] = "gated"
    ransac_reprojection_px: float = 3.0
    refinement_rounds: int = 1
    refinement_iterations: int | None = None
    flip_averaging: bool = False

    def __post_init__(self) -> None:
        if self.pose_solver not in ("gauss_newton", "epnp_ransac"):
            raise ValueError(f"pose_solver must be 'gauss_newton' or 'epnp_ransac', got {self.pose_solver!r}")
        if self.inference_weighting not in ("gated", "weighted"):
            raise ValueError(f"inference_weighting must be 'gated' or 'weighted', got {self.inference_weighting!r}")
        if int(self.refinement_rounds) < 1:
            raise ValueError(f"refinement_rounds must be >= 1, got {self.refinement_rounds}")
        if self.refinement_iterations is not None and int(self.refinement_iterations) < 1:
            raise ValueError(f"refinement_iterations must be >= 1 or None, got {self.refinement_iterations}")

    @classmethod
    def from_hparams(cls, hparams: Mapping[str, Any], **overrides: Any) -> CalibratorSettings:
        """The ``inference`` settings of ``hparams`` (a checkpoint's ``hyper_parameters``, nested or
        flat, :func:`~dxq_lightning.model.config.nested_hparams`), then ``overrides``; names a
        checkpoint predates keep their defaults."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ValueError(f"unknown calibrator settings {unknown}; known: {sorted(names)}")
        stored = nested_hparams(hparams).get("inference") or {}
        values = {k: stored[k] for k in names if k in stored and stored[k] is not None}
        values.update(overrides)
        for flag in ("gate_per_axis", "flip_averaging"):
            if flag in values:
                values[flag] = bool(values[flag])
        return cls(**values)
