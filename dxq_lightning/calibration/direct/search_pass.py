"""A search stage's two tools: its objective (on a fixed point set when poses far apart are compared) and Powell.

Shared by the branches of :func:`~dxq_lightning.calibration.direct.refine.refine_views` and the wider search
around their chosen result (:mod:`~dxq_lightning.calibration.direct.wide_search`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import minimize

from dxq_lightning.calibration.direct.objective import JointObjective
from dxq_lightning.calibration.direct.overlap import in_view_throughout
from dxq_lightning.calibration.direct.schedule import Stage
from dxq_lightning.calibration.direct.views import FrameView


def stage_objective(
    views: Sequence[FrameView], stage: Stage, bins: int, measure: str, poses: np.ndarray | None = None
) -> JointObjective:
    """The stage's objective on the points in view under every one of ``poses (M, 6)`` (None: all points)."""
    keep = None if poses is None else [in_view_throughout(v, poses) for v in views]
    return JointObjective(
        views, stage.level, bins, measure=measure, point_step=stage.point_step,
        info_weight=stage.info_weight, edge_weight=stage.edge_weight, edge_tau=stage.edge_tau,
        gradient_weight=stage.gradient_weight, gradient_range_m=stage.gradient_range_m, keep=keep,
    )  # fmt: skip


def powell(
    objective: JointObjective, p0: np.ndarray, free: np.ndarray, stage: Stage, bounds: np.ndarray
) -> np.ndarray:
    """Minimise over the ``free (6,)`` axes of ``p0 (6,)`` (m, rad) with the stage's per-axis steps, within
    ``bounds (2, 6)`` and the stage's trust region; returns the full ``(6,)``.

    Returns the best point evaluated, not SciPy's ``res.x``: with bounds, SciPy's Powell can
    end on a point worse than its start on a rough objective.
    """
    steps = np.array([stage.step_m] * 3 + [np.deg2rad(stage.step_deg)] * 3)[free]
    # a grid cell may lie beyond the bound, further than the trust region reaches: its trust region would
    # then be empty (SciPy refuses bounds whose upper end is below the lower); start at the nearest allowed point
    p0 = np.clip(p0, bounds[0], bounds[1])
    p = p0.copy()
    best = [objective(p0), p0.copy()]

    def f(x: np.ndarray) -> float:
        p[free] = x * steps
        value = objective(p)
        if value < best[0]:
            best[0], best[1] = value, p.copy()
        return value

    lo = np.maximum(bounds[0][free], p0[free] - stage.radius * steps) / steps
    hi = np.minimum(bounds[1][free], p0[free] + stage.radius * steps) / steps
    options = {"xtol": 0.05, "ftol": 1e-7, "maxfev": 600}
    minimize(f, p0[free] / steps, method="Powell", bounds=list(zip(lo, hi)), options=options)
    return best[1]
