"""The search's schedule: its stages, the two branches, the arbiter, and the grids that start Powell.

A :class:`Stage` is one Powell search on one pyramid level with one set of the objective's terms, optionally
from the best cells of a grid (:func:`_grid_cells`, :func:`_grid_starts`). A :class:`Branch` is a rotation
search and the stages that finish it; :data:`DEFAULT_SCHEDULE` holds the two branches that
:func:`~dxq_lightning.calibration.direct.refine.refine_views` runs, and :data:`ARBITER` picks between them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dxq_lightning.calibration.direct.objective import JointObjective

GRID_STARTS = 3
"""Powell starts from this many of a grid's best cells (no two neighbours): the score has local minima
a few degrees apart, and the best grid cell is not always in the true one's basin."""


@dataclass(frozen=True)
class Stage:
    """One step of the schedule.

    Attributes:
        level: image pyramid level (0: full resolution, each level halves the size).
        point_step: use every ``point_step``-th point.
        step_m, step_deg: initial Powell steps for translation and rotation.
        translation: whether this stage moves the translation (``--estimate all`` only).
        radius: the stage searches within ``radius`` steps of where it starts (a trust region:
            a coarse level may move far, a fine one only refines).
        grid_deg: when > 0, the stage first evaluates the rotations ``{-n g .. n g}^3`` degrees
            around where it starts (``n = grid_steps``) and searches from the :data:`GRID_STARTS` best
            ones that are not neighbours (Powell alone, from a start several degrees off, can settle
            in a local minimum).
        grid: instead, a grid over any axes: ``(axis, step, n)`` for ``{-n step, .., n step}`` (axis 0-2
            in metres, 3-5 in degrees), e.g. a vertical translation with the roll it looks like. Axes the
            search holds are left out.
        repeat: the stage (its grid, if any, and Powell) runs again from its end, up to this many passes in
            all, while a pass ends far from where it began: beyond one grid step on a gridded axis (the
            optimum lay outside the grid), else beyond half the trust region (a long valley: roll against
            height).
        info_weight, edge_weight, edge_tau, gradient_weight, gradient_range_m: the objective's terms
            (:class:`~dxq_lightning.calibration.direct.objective.JointObjective`).
    """

    level: int
    point_step: int
    step_m: float
    step_deg: float
    translation: bool
    radius: float = 4.0
    grid_deg: float = 0.0
    grid_steps: int = 2
    info_weight: float = 1.0
    edge_weight: float = 0.0
    edge_tau: float = 3.0
    gradient_weight: float = 0.0
    gradient_range_m: float = 0.0
    grid: tuple[tuple[int, float, int], ...] = ()
    repeat: int = 1


@dataclass(frozen=True)
class Branch:
    """One hypothesis of the search: the objective's terms decide where a rotation search ends.

    Attributes:
        name: for the log and the result.
        search: the rotation stages, from the start.
        finish: the stages (with the translation) that continue from ``search`` when this branch wins.
    """

    name: str
    search: tuple[Stage, ...]
    finish: tuple[Stage, ...]


W_INFO = 20.0
"""NID moves about 20 times less per degree than the edge contrast; this puts them on one scale."""
W_GRADIENT = 1.0
"""The gradient-orientation term moves by about as much per degree as the scaled NID."""
GRADIENT_RANGE_M = 15.0
"""Points nearer than this count less in the gradient term
(:func:`~dxq_lightning.calibration.direct.objective.range_weight`): a translation error of a few
centimetres looks like a rotation error of a degree at a few metres."""


def _edges_branch() -> Branch:
    terms = dict(info_weight=W_INFO, edge_weight=1.0)
    joint = dict(info_weight=W_INFO, edge_weight=0.5, gradient_weight=W_GRADIENT, gradient_range_m=GRADIENT_RANGE_M)
    return Branch(
        "edges",
        search=(
            # on a half-size image: a 1.5-degree grid over +-3, then Powell within +-2.25 degrees of its best
            # (again around the end when it left the grid)
            Stage(1, point_step=4, step_m=0.02, step_deg=0.75, translation=False, grid_deg=1.5, radius=3.0,
                  repeat=2, **terms),
            Stage(1, point_step=2, step_m=0.02, step_deg=0.4, translation=False, radius=3.0, **terms),
        ),
        finish=(
            # then rotation and translation together, from the best cells of a grid over the lateral and
            # vertical translation and the roll and yaw they look like (parallax): with the translation
            # several centimetres off, the rotation search ends a degree or two off in roll, in a minimum
            # of its own that no search of one of them alone leaves
            Stage(1, point_step=2, step_m=0.02, step_deg=0.25, translation=True, repeat=2,
                  grid=((1, 0.04, 1), (2, 0.04, 1), (3, 1.0, 2), (5, 1.0, 2)), **joint),
            Stage(0, point_step=1, step_m=0.01, step_deg=0.1, translation=True, radius=3.0, repeat=2, **joint),
        ),
    )  # fmt: skip


def _gradients_branch() -> Branch:
    terms = dict(info_weight=W_INFO, gradient_weight=W_GRADIENT, gradient_range_m=GRADIENT_RANGE_M)
    return Branch(
        "gradients",
        search=(
            # the basin is about a degree wide: a 1-degree grid over +-3 at half size, then Powell
            # at full size (where the term is sharper) within +-3 degrees of its best; a start 5 degrees
            # off lies outside the grid, so the grid runs again around the end when it moved beyond it
            Stage(1, point_step=2, step_m=0.02, step_deg=0.75, translation=False, grid_deg=1.0, grid_steps=3,
                  radius=3.0, repeat=2, **terms),
            Stage(0, point_step=2, step_m=0.01, step_deg=0.5, translation=False, radius=6.0, **terms),
        ),
        finish=(),  # the term's translation minimum is biased on vegetation: the start's is kept
    )  # fmt: skip


DEFAULT_SCHEDULE = (
    # depth edges: a wide basin on streets (poles, cars), misled by the silhouettes of vegetation
    _edges_branch(),
    # reflectance-gradient orientation: not fooled by silhouettes, but a narrow basin
    _gradients_branch(),
)
"""The branches run from the start, each to its end; :data:`ARBITER` picks the better result."""
ARBITER = Stage(0, point_step=1, step_m=0.01, step_deg=0.1, translation=False, info_weight=W_INFO,
                gradient_weight=W_GRADIENT, gradient_range_m=GRADIENT_RANGE_M)  # fmt: skip
"""Scores the branches' results at full resolution: information and gradient orientation, the two
terms whose minimum lies at the true extrinsic on streets and on vegetation alike (no depth edges)."""


def _grid_cells(stage: Stage, free: np.ndarray) -> np.ndarray:
    """``(M, 6)`` offsets (m, rad) of the stage's grid over its free axes, the centre first; ``(0, 6)``: no grid.

    ``grid_deg > 0``: ``{-n g, .., n g}^3`` over the rotation (``n = grid_steps``); ``grid``: the product of
    ``{-n s, .., n s}`` over each ``(axis, s, n)`` it names (``s`` in m or deg).
    """
    spans = [(a, np.deg2rad(s) if a >= 3 else s, n) for a, s, n in stage.grid if free[a]]
    if stage.grid_deg > 0:
        spans = [(a, np.deg2rad(stage.grid_deg), stage.grid_steps) for a in (3, 4, 5)]
    if not spans:
        return np.zeros((0, 6))
    ticks = [[0.0] + [float(sign * k) for k in range(1, n + 1) for sign in (-1, 1)] for _, _, n in spans]
    index = np.stack(np.meshgrid(*ticks, indexing="ij"), -1).reshape(-1, len(spans))
    cells = np.zeros((len(index), 6))
    for j, (axis, step, _) in enumerate(spans):
        cells[:, axis] = index[:, j] * step
    return cells


def _grid_starts(objective: JointObjective, p: np.ndarray, cells: np.ndarray, count: int = 1) -> list[np.ndarray]:
    """The ``count`` best of the poses ``p + cells (M, 6)`` (from :func:`_grid_cells`), best first.

    Ties: the earlier cell (``p`` itself) first. No two are neighbours on the grid (each is the best of its own
    surroundings), so they start Powell in different basins.
    """
    spacing = np.array([np.abs(c[c != 0]).min(initial=np.inf) for c in cells.T])
    index = np.where(np.isfinite(spacing), cells / np.where(np.isfinite(spacing), spacing, 1.0), 0.0)
    values = np.array([objective(p + c) for c in cells])
    chosen: list[int] = []
    for i in np.argsort(values, kind="stable"):
        if all(np.abs(index[i] - index[j]).max() > 1.5 for j in chosen):
            chosen.append(int(i))
        if len(chosen) == count:
            break
    return [p + cells[i] for i in chosen]
