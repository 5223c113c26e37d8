"""Photometric augmentation of the camera image for training (``data.augment``).

Only the image's appearance changes (exposure, contrast, colour, gamma, sensor noise, focus):
never its geometry, because the ground truth is the projection of the scan into *this* image,
pixel by pixel. A crop, flip or resize would have to move ``K`` and the flow with it; the
dataset already does that once, when it fits a frame to the network size.

Why: the shipped models train on procedural scenes, whose images are cleaner and more saturated
than a real camera's (KITTI's colour cameras, KITTI-360's greyish exposure, motion blur, noise).
Varying the appearance keeps the RGB encoder from relying on the renderer's exact colours.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from kornia import augmentation as KA


@dataclass
class PhotometricAugmentation:
    """Random appearance changes of the training images, drawn per sample.

    Every sample is changed with probability ``p``; a changed sample gets all of the
    colour changes below (each drawn from its range), then noise and blur with their own
    probabilities. ``0`` (or ``[1, 1]`` for gamma) turns one change off.

    Attributes:
        p: probability that a sample's appearance is changed at all.
        brightness: additive brightness offset drawn from ``[-b, b]`` (image in ``[0, 1]``).
        contrast: contrast factor drawn from ``[1 - c, 1 + c]``.
        saturation: saturation factor drawn from ``[1 - s, 1 + s]``.
        hue: hue shift drawn from ``[-h, h]`` in turns (``0.5`` = half the colour circle).
        gamma: gamma exponent range ``[lo, hi]``.
        grayscale_p: probability that a changed sample loses its colour (a mono camera).
        noise_std: standard deviation of additive Gaussian noise (``0`` disables).
        noise_p: probability of noise on a changed sample.
        blur_sigma: Gaussian blur sigma range in pixels (``[0, 0]`` disables).
        blur_p: probability of blur on a changed sample.
    """

    p: float = 0.8
    brightness: float = 0.15
    contrast: float = 0.3
    saturation: float = 0.4
    hue: float = 0.03
    gamma: tuple[float, float] = (0.7, 1.4)
    grayscale_p: float = 0.1
    noise_std: float = 0.02
    noise_p: float = 0.5
    blur_sigma: tuple[float, float] = (0.3, 1.2)
    blur_p: float = 0.2

    def __post_init__(self) -> None:
        def fail(name: str, value, why: str):
            raise ValueError(f"data.augment.{name}: {why}, got {value!r}")

        for name in ("p", "grayscale_p", "noise_p", "blur_p"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:  # also rejects NaN
                fail(name, value, "must be a probability in [0, 1]")
        for name, top in (("brightness", 1.0), ("contrast", 1.0), ("saturation", 1.0), ("hue", 0.5)):
            value = getattr(self, name)
            if not 0.0 <= value <= top:
                fail(name, value, f"must be in [0, {top:g}]")
        if not 0.0 <= self.noise_std <= 0.5:
            fail("noise_std", self.noise_std, "must be in [0, 0.5] (the image is in [0, 1])")
        for name in ("gamma", "blur_sigma"):
            pair = tuple(float(v) for v in getattr(self, name))
            if len(pair) != 2 or not (0.0 <= pair[0] <= pair[1]) or not all(map(math.isfinite, pair)):
                fail(name, list(getattr(self, name)), "must be a range [lo, hi] with 0 <= lo <= hi")
            setattr(self, name, pair)
        if self.gamma[0] <= 0.0:
            fail("gamma", list(self.gamma), "the exponents must be > 0")

    def build(self) -> torch.nn.Module:
        """The augmentation as a Kornia module: ``(B, 3, H, W)`` in ``[0, 1]`` -> same shape, in ``[0, 1]``."""
        colour = [
            KA.ColorJiggle(self.brightness, self.contrast, self.saturation, self.hue, p=1.0),
            KA.RandomGamma(self.gamma, p=1.0),
        ]
        if self.grayscale_p > 0:
            colour.append(KA.RandomGrayscale(p=self.grayscale_p))
        after = []
        if self.noise_std > 0 and self.noise_p > 0:
            after.append(KA.RandomGaussianNoise(std=self.noise_std, p=self.noise_p))
        if self.blur_sigma[1] > 0 and self.blur_p > 0:
            # the kernel covers +-3 sigma of the widest blur
            kernel = 2 * math.ceil(3 * self.blur_sigma[1]) + 1
            sigma = (max(self.blur_sigma[0], 1e-3), self.blur_sigma[1])
            after.append(KA.RandomGaussianBlur(kernel, sigma, p=self.blur_p))
        return _Photometric(KA.ImageSequential(*colour), KA.ImageSequential(*after) if after else None, self.p)


class _Photometric(torch.nn.Module):
    """Colour changes on a random subset of the batch, then noise / blur on that subset."""

    def __init__(self, colour: torch.nn.Module, after: torch.nn.Module | None, p: float) -> None:
        super().__init__()
        self.colour, self.after, self.p = colour, after, p

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """``(B, 3, H, W)`` in ``[0, 1]`` -> a new ``(B, 3, H, W)`` in ``[0, 1]``."""
        chosen = torch.rand(image.shape[0], device=image.device) < self.p
        if not bool(chosen.any()):
            return image
        changed = self.colour(image[chosen])
        if self.after is not None:
            changed = self.after(changed)
        out = image.clone()
        out[chosen] = changed.clamp(0.0, 1.0).to(image.dtype)
        return out
