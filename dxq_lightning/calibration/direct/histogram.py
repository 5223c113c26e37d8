"""Soft joint histograms and the information measures computed from them.

Every sample adds its weight to the four bins around its ``(a, b)`` value (bilinear, i.e.
first-order Parzen, binning), and the histogram is then smoothed with a Gaussian kernel.
Both make the histogram, and so the mutual information, a continuous function of the
sample values: an extrinsic that moves a point by a fraction of a pixel changes the
objective by a fraction, not by a jump, which a derivative-free optimiser needs.
"""

from __future__ import annotations

import cv2
import numpy as np

EPS = 1e-12


def soft_joint_histogram(
    a: np.ndarray, b: np.ndarray, bins: int = 32, weights: np.ndarray | None = None, smoothing: float = 1.0
) -> np.ndarray:
    """Bilinearly binned, Gaussian-smoothed joint histogram of values in ``[0, 1]``.

    Args:
        a: ``(N,)`` first variable in ``[0, 1]`` (rows of the histogram).
        b: ``(N,)`` second variable in ``[0, 1]`` (columns).
        bins: bins per variable.
        weights: ``(N,)`` sample weights (default 1).
        smoothing: Gaussian sigma in bins applied after binning (0: none).

    Returns:
        ``(bins, bins)`` float64 histogram whose total equals the summed weights.
    """
    pa = np.clip(a, 0.0, 1.0) * (bins - 1)
    pb = np.clip(b, 0.0, 1.0) * (bins - 1)
    ia = np.minimum(pa.astype(np.int64), bins - 2)
    ib = np.minimum(pb.astype(np.int64), bins - 2)
    fa, fb = pa - ia, pb - ib
    w = np.ones_like(pa) if weights is None else weights
    base = ia * bins + ib
    size = bins * bins
    hist = (
        np.bincount(base, w * (1 - fa) * (1 - fb), size)
        + np.bincount(base + 1, w * (1 - fa) * fb, size)
        + np.bincount(base + bins, w * fa * (1 - fb), size)
        + np.bincount(base + bins + 1, w * fa * fb, size)
    ).reshape(bins, bins)
    # np.bincount of no samples is an int64 array even with weights, which cv2 cannot blur
    hist = hist.astype(np.float64, copy=False)
    if smoothing > 0:
        # constant border would leak mass out; reflect keeps the total
        hist = cv2.GaussianBlur(hist, (0, 0), smoothing, borderType=cv2.BORDER_REFLECT)
    return hist


def entropies(hist: np.ndarray) -> tuple[float, float, float]:
    """``(H(A), H(B), H(A, B))`` in nats of a joint histogram ``(bins_a, bins_b)``."""
    p = hist / max(float(hist.sum()), EPS)
    pa, pb = p.sum(1), p.sum(0)

    def h(q: np.ndarray) -> float:
        q = q[q > EPS]
        return float(-(q * np.log(q)).sum())

    return h(pa), h(pb), h(p.ravel())


def mutual_information(hist: np.ndarray) -> float:
    """``I(A; B) = H(A) + H(B) - H(A, B)`` in nats."""
    ha, hb, hab = entropies(hist)
    return ha + hb - hab


def normalized_information_distance(hist: np.ndarray) -> float:
    """``NID = 1 - I(A; B) / H(A, B)`` in ``[0, 1]``: 0 when one variable fixes the other.

    Unlike the mutual information it does not grow just because the overlap (the number of
    samples) changes, so moving points out of the image is not rewarded.
    """
    ha, hb, hab = entropies(hist)
    return 1.0 - (ha + hb - hab) / max(hab, EPS)
