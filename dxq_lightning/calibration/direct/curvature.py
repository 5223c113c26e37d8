"""How well the optimum pins each axis down: the objective's curvature there, as a confidence.

The Hessian of the objective at the optimum comes from central differences (steps of
:data:`PROBE_M` / :data:`PROBE_DEG`, a few pixels of motion: smaller steps drown in the
sampling noise of the histogram). Its diagonal gives, per axis, the *resolution*: the
displacement along that axis alone that raises the objective by :data:`TOLERANCE`. Its
eigen-decomposition (axes scaled to centimetres and degrees) gives the weakest
combination of axes. An axis whose resolution is coarser than :data:`WEAK_M` /
:data:`WEAK_DEG`, or where the objective is not curved upwards, is reported unobservable.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

AXES = ("tx", "ty", "tz", "roll", "pitch", "yaw")
UNITS = ("cm", "cm", "cm", "deg", "deg", "deg")
PROBE_M = 0.03
PROBE_DEG = 0.3
TOLERANCE = 5e-4
"""Objective rise that defines an axis's resolution: the objective's jitter under 0.005 degree moves
at full resolution is 2e-4 to 6e-4 on the KITTI raw and KITTI-360 frames."""
WEAK_M = 0.05
WEAK_DEG = 0.5


@dataclass
class AxisConfidence:
    """Per-axis curvature at the optimum.

    Attributes:
        curvature: ``(6,)`` second derivative per axis, per cm^2 (translation) and per deg^2
            (rotation); NaN for axes that were not estimated.
        resolution: ``(6,)`` cm / deg: ``sqrt(2 * TOLERANCE / curvature)`` (inf where not curved up).
        observable: ``(6,)`` bool, resolution within :data:`WEAK_M` / :data:`WEAK_DEG`.
        weakest_direction: ``(6,)`` unit eigenvector (cm, deg) of the smallest Hessian eigenvalue.
        eigenvalues: ascending eigenvalues of the estimated block of the Hessian.
        warnings: one line per unobservable axis.
    """

    curvature: np.ndarray
    resolution: np.ndarray
    observable: np.ndarray
    weakest_direction: np.ndarray
    eigenvalues: np.ndarray
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        """Plain-Python per-axis figures for YAML and the report."""
        return {
            "tolerance": TOLERANCE,
            "axes": {
                a: {
                    "curvature": None if np.isnan(c) else float(c),
                    "resolution": None if not np.isfinite(r) else float(r),
                    "unit": u,
                    "observable": bool(o),
                }
                for a, u, c, r, o in zip(AXES, UNITS, self.curvature, self.resolution, self.observable)
            },
            "weakest_direction": {a: float(v) for a, v in zip(AXES, self.weakest_direction)},
            "warnings": list(self.warnings),
        }


def finite_difference_hessian(f: Callable[[np.ndarray], float], x: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``(n, n)`` central-difference Hessian of ``f`` at ``x (n,)`` with per-axis steps ``h (n,)``."""
    n = len(x)
    f0 = f(x)
    E = np.diag(h)
    Hm = np.zeros((n, n))
    for i in range(n):
        Hm[i, i] = (f(x + E[i]) - 2 * f0 + f(x - E[i])) / h[i] ** 2
        for j in range(i):
            Hm[i, j] = Hm[j, i] = (
                f(x + E[i] + E[j]) - f(x + E[i] - E[j]) - f(x - E[i] + E[j]) + f(x - E[i] - E[j])
            ) / (4 * h[i] * h[j])
    return Hm


def axis_confidence(
    objective: Callable[[np.ndarray], float], p: np.ndarray, free: np.ndarray
) -> AxisConfidence:
    """Curvature analysis of ``objective`` at ``p (6,)`` (m, rad) over the ``free (6,)`` axes."""
    from_units = np.array([0.01] * 3 + [np.pi / 180] * 3)[free]  # cm, deg -> m, rad
    h_units = np.array([PROBE_M * 100] * 3 + [PROBE_DEG] * 3)[free]

    def f_units(x: np.ndarray) -> float:  # x in cm / deg over the free axes
        q = p.copy()
        q[free] += x * from_units
        return objective(q)

    Hm = finite_difference_hessian(f_units, np.zeros(int(free.sum())), h_units)
    curvature = np.full(6, np.nan)
    curvature[free] = np.diag(Hm)
    with np.errstate(divide="ignore", invalid="ignore"):
        resolution = np.where(curvature > 0, np.sqrt(2 * TOLERANCE / curvature), np.inf)
    resolution[~free] = np.nan
    weak = np.array([WEAK_M * 100] * 3 + [WEAK_DEG] * 3)
    observable = free & (resolution <= weak)
    eigenvalues, vectors = np.linalg.eigh(Hm)
    weakest = np.zeros(6)
    weakest[free] = vectors[:, 0]
    warnings = [
        f"{AXES[i]} is not observable from these frames: the objective changes by less than {TOLERANCE:g} "
        f"within {'+-' if np.isfinite(resolution[i]) else ''}{resolution[i]:.3g} {UNITS[i]} "
        f"(need {weak[i]:g} {UNITS[i]}); keep a measured value for it"
        for i in range(6)
        if free[i] and not observable[i]
    ]
    return AxisConfidence(curvature, resolution, observable, weakest, eigenvalues, warnings)
