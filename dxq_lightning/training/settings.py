"""The training's own settings: the loss and the optimisation, each declared and checked once.

The model's settings (network, pose layer, inference) are in :mod:`dxq_lightning.model.config`
and :class:`~dxq_lightning.model.CalibratorSettings`; :class:`~dxq_lightning.training.DXQNetModule`
takes all five, and a config sets them as ``model.loss.geodesic_weight``, ``model.optim.lr`` ...
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from dxq_lightning.training.losses import DXQLoss

__all__ = ["LossConfig", "OptimConfig"]


@dataclass(frozen=True)
class LossConfig:
    """What a training step minimises (:class:`~dxq_lightning.training.DXQLoss`).

    The uncertainty term is the inference settings' ``uncertainty`` (one setting: the network's
    sigma is trained the way the pose layer reads it).

    Attributes:
        pose_loss: add the geodesic loss through the differentiable pose layer.
        flow_weight: lambda_f.
        geodesic_weight: lambda_g (the geodesic loss is in metres + radians).
        translation_weight: weight of the geodesic loss's metre part against its radian part (1: the
            paper's plain ``|Log|_1``). Raising it stresses the depth-dependent part of the flow,
            which is all that tells a lateral shift from a yaw turn.
        gamma: flow-loss decay over iterations (paper: 0.8).
        nll_beta: beta-NLL weighting of the uncertainty loss (0: the plain NLL; 1: the flow gets
            the plain L1 gradient), see :func:`~dxq_lightning.training.losses.flow_loss`.
        feature_weight: weight of the auxiliary correlation cross-entropy
            (:func:`~dxq_lightning.training.losses.feature_matching_loss`, not in the paper; 0 disables).
        supervised_iterations: supervise only the last this many GRU iterations' upsampled flow
            (None: every iteration, the paper and RAFT). Their sequence weights are unchanged
            (``gamma^(N-i)``); the earlier iterations, weighted least, skip the mask head and the
            upsampling, which saves time in the forward and the backward.
    """

    pose_loss: bool = True
    flow_weight: float = 1.0
    geodesic_weight: float = 10.0
    translation_weight: float = 1.0
    gamma: float = 0.8
    nll_beta: float = 0.0
    feature_weight: float = 0.0
    supervised_iterations: int | None = None

    def __post_init__(self) -> None:
        if not self.translation_weight >= 0:  # also rejects NaN
            raise ValueError(f"model.loss.translation_weight must be >= 0, got {self.translation_weight}")
        if self.supervised_iterations is not None and not int(self.supervised_iterations) >= 1:
            raise ValueError(
                f"model.loss.supervised_iterations must be >= 1 (or null: all), got {self.supervised_iterations}"
            )

    def criterion(self, uncertainty: str) -> DXQLoss:
        """The loss module (no state of its own) for a network trained with ``uncertainty``."""
        from dxq_lightning.training.losses import DXQLoss

        weights = {k: v for k, v in asdict(self).items() if k not in ("pose_loss", "supervised_iterations")}
        return DXQLoss(uncertainty=uncertainty, **weights)


@dataclass(frozen=True)
class OptimConfig:
    """AdamW with a OneCycle schedule, and the optional encoder-only warm-up.

    Attributes:
        lr: peak learning rate (paper: 3e-5).
        weight_decay: AdamW weight decay (paper: 4e-4).
        pct_start: OneCycle warm-up fraction (widened for short runs, :func:`warmup_fraction`).
        feature_warmup_steps: the first N optimizer steps train only the two encoders, with the
            feature cross-entropy alone (not in the paper; 0 disables). Such a step skips the
            context encoder, the GRU and the pose layer (about a quarter of a full step on the CPU).
            Under DDP the skipped parameters get no gradient in those steps: use
            ``strategy: ddp_find_unused_parameters_true``.
    """

    lr: float = 3e-5
    weight_decay: float = 4e-4
    pct_start: float = 0.05
    feature_warmup_steps: int = 0

    def __post_init__(self) -> None:
        if int(self.feature_warmup_steps) < 0:
            raise ValueError(f"model.optim.feature_warmup_steps must be >= 0, got {self.feature_warmup_steps}")


def warmup_fraction(pct_start: float, total_steps: int) -> float:
    """OneCycle's warm-up fraction, widened so the warm-up lasts at least two steps.

    ``torch.optim.lr_scheduler.OneCycleLR`` divides by ``pct_start * total_steps - 1``, which is 0
    (a ZeroDivisionError) or negative (a nonsense schedule) for short runs such as a fine-tune
    of 20 steps at ``pct_start=0.05``.
    """
    if total_steps <= 3:
        return 0.75  # phase ends at 0.75 T - 1 and T - 1: both steps non-zero
    return min(max(pct_start, 2.0 / total_steps), 0.5)
