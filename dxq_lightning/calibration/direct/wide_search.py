"""A wider search of the arbiter's score around the chosen result: out of a local minimum a few degrees off.

The arbiter's score (information and gradient orientation at full resolution) has its minimum at the true
extrinsic on streets and on vegetation alike, but also local minima 1.5-4 degrees away on each rotation axis
(swept one axis at a time around the truth on the KITTI-360 and KITTI raw sample frames). Each branch searches
near where its own objective leads it, so both can end in such a minimum: on a KITTI-360 start the gradients
branch stopped 3.8 degrees off in yaw and won, because the other branch (depth edges, misled by a hedge's
silhouette) was further off still. Here the arbiter's score itself is searched over a 1-degree grid of rotations,
+-4 degrees around the chosen result (the translation held at the result's), on the points in view under every
corner of that box; Powell (finer steps, every point) runs from the best cells that are not neighbours, the
result's own among them when it is one of the best, and an end replaces the result only when it scores better
on the points in view under all the poses compared and stays within the start range.

The translation is the chosen branch's, fitted jointly with that branch's rotation. When the search moves the
rotation by more than :data:`REFIT_TRANSLATION_DEG`, that translation was fitted to a wrong rotation (it absorbs
part of the rotation's error: on a KITTI-360 start the depth-edges branch ended 3.5 degrees off with its
translation 9 cm the wrong way, and the search then found the rotation to 0.44 degree), so it goes back to the
start's, which the gradients branch holds anyway.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from dxq_lightning.calibration.direct.arbiter import within_start_range
from dxq_lightning.calibration.direct.overlap import box_corners
from dxq_lightning.calibration.direct.schedule import (
    ARBITER,
    GRADIENT_RANGE_M,
    GRID_STARTS,
    W_GRADIENT,
    W_INFO,
    Stage,
    _grid_cells,
    _grid_starts,
)
from dxq_lightning.calibration.direct.search_pass import powell, stage_objective
from dxq_lightning.calibration.direct.views import FrameView

_TERMS = {"info_weight": W_INFO, "gradient_weight": W_GRADIENT, "gradient_range_m": GRADIENT_RANGE_M}
WIDE_MIN_FRAMES = 8
"""The search runs on this many frames or more. On fewer the score's minima are not where the truth is: on four
of the KITTI raw sample frames (0, 6, 13, 19) a roll 3 degrees off scores better than the truth on every one of
them, and the search moves there from the truth; on 8 and on all 20 it stays at the truth."""
REFIT_TRANSLATION_DEG = 1.0
"""A move of the rotation beyond this (the largest angle, degrees) sets the translation back to the start's."""
WIDE_GRID = Stage(0, point_step=2, step_m=0.01, step_deg=0.5, translation=False, grid_deg=1.0, grid_steps=4,
                  **_TERMS)  # fmt: skip
"""The grid: the arbiter's terms at full size on every second point, rotations ``{-4 .. 4}^3`` degrees (729)."""
WIDE_POWELL = Stage(0, point_step=1, step_m=0.01, step_deg=0.25, translation=False, radius=3.0, **_TERMS)
"""Powell from the grid's best cells, within 0.75 degree of each."""


@dataclass
class WideSearch:
    """What the wider search found around the chosen result.

    Attributes:
        before: ``(6,)`` the chosen result's correction (m, deg).
        ends: ``(K, 6)`` where Powell ended from each of the grid's best cells (m, deg); the result's own
            cell among them when it is one of the best.
        scores: the arbiter's score of ``before`` and of every end, on the points in view under all of them.
        in_range: whether each end stays within the start range.
        replaced: whether an end replaced the result (it scored better and stayed within the range; a
            polish of the result's own cell counts).
        translation_reset: whether the rotation moved beyond :data:`REFIT_TRANSLATION_DEG`, so that the
            translation went back to the start's.
        after: ``(6,)`` the correction it returned (m, deg).
        evaluations: objective evaluations.
    """

    before: np.ndarray
    ends: np.ndarray
    scores: list[float] = field(default_factory=list)
    in_range: list[bool] = field(default_factory=list)
    replaced: bool = False
    translation_reset: bool = False
    after: np.ndarray | None = None
    evaluations: int = 0

    @property
    def moved_deg(self) -> float:
        """How far the rotation moved, the largest of the three angles (degrees)."""
        return 0.0 if self.after is None else float(np.abs(self.after[3:] - self.before[3:]).max())

    def as_dict(self) -> dict:
        """Plain-Python figures for ``extrinsic.yaml``."""
        return {
            "replaced": self.replaced,
            "moved_deg": round(self.moved_deg, 4),
            "translation_back_to_start": self.translation_reset,
            "score_of_result": float(self.scores[0]) if self.scores else None,
            "ends": [
                {"correction": [round(float(v), 6) for v in end], "score": float(s), "within_start_range": bool(r)}
                for end, s, r in zip(self.ends, self.scores[1:], self.in_range)
            ],
        }


def search_wider(
    views: Sequence[FrameView],
    p: np.ndarray,
    bins: int,
    measure: str,
    bounds: np.ndarray,
    start_range: tuple[float, float] | None,
    grid: Stage = WIDE_GRID,
    finish: Stage = WIDE_POWELL,
) -> tuple[np.ndarray, WideSearch]:
    """Search the arbiter's score over rotations around the result ``p (6,)`` (m, rad); returns the new ``p``.

    Grid cells whose correction leaves ``start_range`` (m, deg; None: no limit) are not scored, and an end
    beyond it cannot win. Ties go to ``p``. The translation stays ``p``'s unless the rotation moves by more
    than :data:`REFIT_TRANSLATION_DEG`; then it is the start's (zero).
    """
    free = np.array([False] * 3 + [True] * 3)
    cells = _grid_cells(grid, free)
    if start_range is not None:
        cells = cells[[within_start_range(p + c, start_range) for c in cells]]
    before = np.concatenate([p[:3], np.rad2deg(p[3:])])
    if len(cells) < 2:  # only the result itself is within the range: nothing to compare
        return p, WideSearch(before, np.zeros((0, 6)))
    objective = stage_objective(views, grid, bins, measure, box_corners(p, np.abs(cells).max(0)))
    starts = _grid_starts(objective, p, cells, GRID_STARTS)  # the result's own cell too: Powell polishes it
    search = stage_objective(views, finish, bins, measure)
    ends = [powell(search, q, free, finish, bounds) for q in starts]
    judge = stage_objective(views, ARBITER, bins, measure, np.stack([p, *ends]))
    scores = [judge(q) for q in (p, *ends)]
    inside = [start_range is None or within_start_range(q, start_range) for q in ends]
    better = [k for k in range(len(ends)) if inside[k] and scores[k + 1] < scores[0]]
    found = WideSearch(
        before,
        np.array([np.concatenate([q[:3], np.rad2deg(q[3:])]) for q in ends]).reshape(-1, 6),
        [float(s) for s in scores],
        inside,
        replaced=bool(better),
        evaluations=objective.evaluations + search.evaluations + judge.evaluations,
    )
    if better:
        p = ends[min(better, key=lambda k: scores[k + 1])]
    if found.replaced and np.abs(np.rad2deg(p[3:]) - before[3:]).max() > REFIT_TRANSLATION_DEG and p[:3].any():
        p = np.concatenate([np.zeros(3), p[3:]])  # fitted jointly with a rotation that was wrong
        found.translation_reset = True
    found.after = np.concatenate([p[:3], np.rad2deg(p[3:])])
    return p, found
