"""The model's settings, each declared once, and the layout of a checkpoint's hyper-parameters.

:class:`NetworkConfig` builds :class:`~dxq_lightning.model.DXQNet`, :class:`PoseLayerConfig` builds
:class:`~dxq_lightning.model.GaussNewtonPose`; the inference settings are
:class:`~dxq_lightning.model.CalibratorSettings`, and the training's loss and optimisation settings
live in :mod:`dxq_lightning.training.settings`. Each class checks its own values (or leaves them to
the module it builds, which checks them once).

A checkpoint stores them as plain nested dicts (``torch.load(weights_only=True)`` reads them)::

    {"network": {...}, "pose_layer": {...}, "inference": {...}, "loss": {...}, "optim": {...},
     "panel_every_n_steps": 500, "init_from": None}

Checkpoints written before the settings were nested hold one flat dict (``size``,
``gn_iterations``, ``pose_weight``, ``lr`` ...); :func:`nested_hparams` reads both layouts, so the
shipped checkpoints load unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar, Literal

from dxq_lightning.model.dxqnet import DXQNet
from dxq_lightning.model.gauss_newton import DEFAULT_PRIOR_SIGMAS, GaussNewtonPose

__all__ = ["FLAT_NAMES", "SECTIONS", "NetworkConfig", "PoseLayerConfig", "nested_hparams"]

SECTIONS = ("network", "pose_layer", "inference", "loss", "optim")
"""The nested groups of a checkpoint's hyper-parameters (and of ``model:`` in a config)."""


@dataclass(frozen=True)
class NetworkConfig:
    """The flow network's architecture and GRU iterations (checked by :class:`DXQNet`).

    Attributes:
        size: ``"paper"`` or ``"small"`` (1.5 M parameters: CPU training and tests).
        iterations: GRU iterations N (paper: 12).
        corr: ``"all_pairs"`` correlation volume or ``"on_demand"`` lookup (same numbers, less memory).
        radius: correlation lookup radius.
        size_config: overrides of the network's channel sizes.
        encoder_init: ``"mirrored"`` starts the depth encoder as a copy of the RGB encoder
            (separate weights, shared starting point).
        depth_dilation: odd ``k`` of a ``k x k`` max filter densifying the depth input (1: none, the paper).
        context_input: what the context encoder sees: ``"depth_rgb"`` (the depth image and the
            pixel-aligned RGB image) or ``"depth"`` (the depth image only, as in RAFT).
        global_motion: the GRU also sees a code pooled from the whole image's motion features
            (zero at the start, so weights trained without it load and compute the same).
        lidar_intensity: the network also sees the LiDAR intensity, normalised per frame to its
            empirical CDF over the drawn pixels (a second channel of the depth and context encoders'
            input; weights trained without it load with zero weights on that channel).
    """

    size: str = "paper"
    iterations: int = 12
    corr: Literal["all_pairs", "on_demand"] = "all_pairs"
    radius: int = 4
    size_config: dict[str, Any] | None = None
    encoder_init: Literal["independent", "mirrored"] = "independent"
    depth_dilation: int = 1
    context_input: Literal["depth_rgb", "depth"] = "depth_rgb"
    global_motion: bool = False
    lidar_intensity: bool = False

    WEIGHT_FIELDS: ClassVar[tuple[str, ...]] = (
        "size",
        "size_config",
        "radius",
        "context_input",
        "encoder_init",
        "depth_dilation",
        "global_motion",
        "lidar_intensity",
    )
    """The fields trained weights are tied to (the others may change after training)."""

    def build(self) -> DXQNet:
        """The network with fresh weights."""
        return DXQNet(**asdict(self))


@dataclass(frozen=True)
class PoseLayerConfig:
    """The Gauss-Newton pose layer's settings (checked by :class:`GaussNewtonPose`).

    Attributes:
        iterations: Gauss-Newton iterations.
        prior_strength: Gaussian prior on the correction of ``T_init`` (MAP instead of least
            squares; not in the paper, 0 disables). It steadies the translation while the flow is
            too noisy to observe it.
        prior_sigmas: the prior's ``(sigma_t, sigma_r)`` in metres and radians (default: the
            standard deviation of uniform +-10 cm / +-5 deg perturbations).
        huber_delta: Huber kernel on each point's residual (pixels at the network's input size;
            not in the paper, ``None`` disables): a point whose corrected pixel stays more than
            ``delta`` from its reprojection pulls with weight ``delta / |r|``. Used in training too.
    """

    iterations: int = 10
    prior_strength: float = 0.0
    prior_sigmas: tuple[float, float] = DEFAULT_PRIOR_SIGMAS
    huber_delta: float | None = None

    def build(self) -> GaussNewtonPose:
        """The pose layer (no learnable weights; its buffers hold the prior)."""
        return GaussNewtonPose(
            iterations=self.iterations,
            prior_strength=self.prior_strength,
            prior_sigmas=tuple(self.prior_sigmas),
            huber_delta=self.huber_delta,
        )


FLAT_NAMES: dict[str, tuple[str, str]] = {
    **{f.name: ("network", f.name) for f in fields(NetworkConfig)},
    "gn_iterations": ("pose_layer", "iterations"),
    "pose_prior_strength": ("pose_layer", "prior_strength"),
    "pose_prior_sigmas": ("pose_layer", "prior_sigmas"),
    "pose_huber_delta": ("pose_layer", "huber_delta"),
    **{
        name: ("inference", name)
        for name in (
            "pose_solver",
            "uncertainty",
            "gate_threshold",
            "gate_normalisation",
            "gate_per_axis",
            "inference_weighting",
            "ransac_reprojection_px",
            "refinement_rounds",
            "refinement_iterations",
            "flip_averaging",
        )
    },
    "pose_loss": ("loss", "pose_loss"),
    "flow_weight": ("loss", "flow_weight"),
    "pose_weight": ("loss", "geodesic_weight"),
    "pose_translation_weight": ("loss", "translation_weight"),
    "gamma": ("loss", "gamma"),
    "nll_beta": ("loss", "nll_beta"),
    "feature_loss_weight": ("loss", "feature_weight"),
    "supervised_iterations": ("loss", "supervised_iterations"),
    "feature_warmup_steps": ("optim", "feature_warmup_steps"),
    "lr": ("optim", "lr"),
    "weight_decay": ("optim", "weight_decay"),
    "pct_start": ("optim", "pct_start"),
}
"""A flat (earlier) hyper-parameter name -> ``(section, field)`` of the nested layout."""


def nested_hparams(hparams: Mapping[str, Any]) -> dict[str, Any]:
    """A checkpoint's hyper-parameters in the nested layout, whichever layout they were written in.

    Flat names (:data:`FLAT_NAMES`) and dotted ones (``"inference.refinement_rounds"``, as
    ``dxq export-checkpoint --set`` takes them) go into their section; sections already nested are
    kept, a flat or dotted name given as well wins over the nested value. Any other name (the
    top-level ``panel_every_n_steps``, ``init_from``, Lightning's ``_instantiator``, or a name no
    version had) stays where it is, for the checker to accept or refuse.

    Args:
        hparams: a checkpoint's ``hyper_parameters``, or updates to them.

    Returns:
        A new dict; the input is not modified.
    """
    nested: dict[str, Any] = {}
    placed: dict[tuple[str, str], Any] = {}
    for name, value in hparams.items():
        section, dot, field = str(name).partition(".")
        if name in FLAT_NAMES:
            placed[FLAT_NAMES[name]] = value
        elif dot and section in SECTIONS:
            placed[(section, field)] = value
        elif name in SECTIONS and isinstance(value, Mapping):
            nested.setdefault(name, {}).update(value)
        else:
            nested[name] = value
    for (section, field), value in placed.items():
        if not isinstance(nested.get(section, {}), Mapping):
            continue  # a section that is not a mapping: left for the checker to refuse
        nested.setdefault(section, {})[field] = value
    return nested
