"""``refine_extrinsic``: coarse-to-fine derivative-free search of the joint information objective.

Why Powell (SciPy): the objective is a sum over ~10^5 bilinearly sampled points through a
soft histogram, cheap to evaluate (tens of milliseconds) but only piecewise smooth, and its
slope along the weakly observed axes is of the order of the sampling noise. Powell's
line searches along conjugate directions need no gradient, take bounds, and with per-axis
initial steps they move each axis on its own scale; gradients through a differentiable
histogram would add autograd cost and still see the same bilinear kinks.

Coarse to fine (the stages: :mod:`~dxq_lightning.calibration.direct.schedule`): the rotation is searched first on a half-size, blurred level of the image
pyramid (a grid of rotations, then Powell from the best), and the search ends at full resolution
with small steps; every stage stays within a few of its steps of where it began.

Two branches: the rotation is searched twice from the start, once with the depth-edge term
and once with the gradient-orientation term (each with the information term). The edges give
a wide basin on streets but are pulled off by the silhouettes of vegetation; the gradient
orientation is not, but its basin is narrow. A grid stage whose result left its grid runs again
around it (:attr:`~dxq_lightning.calibration.direct.schedule.Stage.repeat`): a start 5 degrees off lies
outside a +-3 degree grid.

The edges branch finishes with rotation and translation together: a grid over the lateral and vertical
translation and the roll and yaw they look like, then Powell from its best cells, the stage run again
around its end when that left the grid (:attr:`~dxq_lightning.calibration.direct.schedule.Stage.repeat`).
With the translation
held several centimetres off, the rotation absorbs the offset (a wrong height looks like a roll where the
near structure lies to one side) and ends in a minimum of its own. Each branch runs to its end, and the
full-resolution sum of information and gradient orientation (:data:`ARBITER`) picks the better result
among those that stayed within the start range (:mod:`~dxq_lightning.calibration.direct.arbiter`). That score
has local minima a few degrees apart, and both branches can end in one: it is then searched itself, over a
+-4 degree grid of rotations around the chosen result (:mod:`~dxq_lightning.calibration.direct.wide_search`).

Powell starts from the few best grid cells that are not neighbours (:data:`GRID_STARTS`). Poses degrees
apart (grid cells, the ends of those starts, the branches) are compared on one fixed set of points, those
in view under all of them (:mod:`~dxq_lightning.calibration.direct.overlap`): otherwise a pose can win
only by moving poorly matching points out of the image.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from dxq_lightning.calibration.direct.arbiter import START_RANGE, Arbitration, choose
from dxq_lightning.calibration.direct.curvature import AxisConfidence, axis_confidence
from dxq_lightning.calibration.direct.objective import correction_matrix
from dxq_lightning.calibration.direct.overlap import box_corners
from dxq_lightning.calibration.direct.schedule import (  # noqa: F401 -- re-exported
    ARBITER,
    DEFAULT_SCHEDULE,
    GRADIENT_RANGE_M,
    GRID_STARTS,
    W_GRADIENT,
    W_INFO,
    Branch,
    Stage,
    _grid_cells,
    _grid_starts,
)
from dxq_lightning.calibration.direct.search_pass import powell, stage_objective
from dxq_lightning.calibration.direct.views import FrameView, prepare_view
from dxq_lightning.calibration.direct.wide_search import WIDE_MIN_FRAMES, WideSearch, search_wider
from dxq_lightning.data.frame import Frame

logger = logging.getLogger(__name__)

ESTIMATES = ("all", "rotation")
AXES = ("tx", "ty", "tz", "roll", "pitch", "yaw")


@dataclass
class DirectResult:
    """What :func:`refine_extrinsic` found.

    Attributes:
        T: ``(4, 4)`` the refined extrinsic of the first frame (``T_start[0] @ correction``).
        correction: ``(4, 4)`` ``D`` in the LiDAR frame; frame ``i``'s result is ``T_start_i @ D``.
        parameters: ``(6,)`` ``D`` as ``tx, ty, tz`` (m), ``roll, pitch, yaw`` (deg).
        objective_start, objective_final: the objective at full resolution before and after.
        measure: ``"nid"`` or ``"mi"``.
        estimate: ``"all"`` or ``"rotation"``.
        confidence: per-axis curvature analysis at the optimum.
        frames: number of frames used; points: their points near the view.
        evaluations: objective evaluations in all.
        branch: the branch of the schedule whose result won (``"edges"`` or ``"gradients"``).
        warnings: what the result cannot be trusted for (unobservable axes ...).
        branches: every branch's final correction ``(6,)`` (m, deg), by name.
        arbitration: the arbiter's scores, which results stayed within the start range, and why one won.
        wide_search: the wider search of the arbiter's score around the chosen branch's result (None: not run).
    """

    T: np.ndarray
    correction: np.ndarray
    parameters: np.ndarray
    objective_start: float
    objective_final: float
    measure: str
    estimate: str
    confidence: AxisConfidence
    frames: int
    points: int
    evaluations: int
    warnings: list[str] = field(default_factory=list)
    branch: str = ""
    branches: dict[str, np.ndarray] = field(default_factory=dict)
    arbitration: Arbitration | None = None
    wide_search: WideSearch | None = None

    def transforms(self, T_starts: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Every frame's refined extrinsic ``T_start_i @ D``."""
        return [np.asarray(T) @ self.correction for T in T_starts]


MAX_TRANSLATION_M = 0.3
MAX_ROTATION_DEG = 10.0
"""The search's bounds per axis around the start (:func:`search_bounds`)."""


def search_bounds(max_translation_m: float = MAX_TRANSLATION_M, max_rotation_deg: float = MAX_ROTATION_DEG) -> np.ndarray:
    """``(2, 6)`` lower and upper bounds of a correction ``p`` (m, rad)."""
    limit = np.array([max_translation_m] * 3 + [np.deg2rad(max_rotation_deg)] * 3)
    return np.stack([-limit, limit])


def pyramid_levels(schedule: Sequence[Branch] = DEFAULT_SCHEDULE) -> int:
    """How many image pyramid levels :func:`prepare_view` must build for ``schedule`` (and the arbiter)."""
    return 1 + max(s.level for b in schedule for s in (*b.search, *b.finish, ARBITER))


def _moved_far(stage: Stage, free: np.ndarray, before: np.ndarray, after: np.ndarray) -> bool:
    """Whether a pass of ``stage`` ended far from where it began: beyond one grid step on a gridded axis
    (the grid did not cover where it went), else beyond half the trust region on a free axis."""
    cells = _grid_cells(stage, free)
    if len(cells):
        spacing = np.array([np.abs(c[c != 0]).min(initial=np.inf) for c in cells.T])
        return bool((np.abs(after - before) > spacing + 1e-12).any())
    steps = np.array([stage.step_m] * 3 + [np.deg2rad(stage.step_deg)] * 3)
    return bool((np.abs(after - before)[free] > 0.5 * stage.radius * steps[free]).any())


def viewing_axis(T_start: np.ndarray, min_cosine: float = 0.9) -> int | None:
    """The LiDAR translation axis (0, 1, 2) within ~25 degrees of the camera's optical axis, if any."""
    optical = np.asarray(T_start)[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # camera z in LiDAR coordinates
    axis = int(np.argmax(np.abs(optical)))
    return axis if abs(optical[axis]) >= min_cosine else None


def refine_views(
    views: Sequence[FrameView],
    estimate: str = "all",
    measure: str = "nid",
    bins: int = 32,
    schedule: Sequence[Branch] = DEFAULT_SCHEDULE,
    max_rotation_deg: float = MAX_ROTATION_DEG,
    max_translation_m: float = MAX_TRANSLATION_M,
    hold_viewing_axis: bool = True,
    progress: Callable[[int, int, str], None] | None = None,
    start_range: tuple[float, float] | None = START_RANGE,
    arbiter: Stage = ARBITER,
    wide_search: bool = True,
) -> DirectResult:
    """:func:`refine_extrinsic` on frames already prepared with :func:`prepare_view`.

    ``start_range`` (m, deg per axis; None: no check): branch results that moved beyond it are set aside
    while another stays inside (:func:`~dxq_lightning.calibration.direct.arbiter.choose`); ``arbiter``
    scores the branches' results; ``wide_search`` then searches the arbiter's score over +-4 degrees around
    the chosen one (:func:`~dxq_lightning.calibration.direct.wide_search.search_wider`, a minute or two), on
    :data:`~dxq_lightning.calibration.direct.wide_search.WIDE_MIN_FRAMES` frames or more.

    ``progress(done, total, step)``, when given, is called when a stage of the search starts
    (``done`` unchanged, ``step`` says what runs) and when it ends (``done`` one more); a long run
    takes minutes. ``total`` counts every stage of every branch (each runs to its end).
    """
    if estimate not in ESTIMATES:
        raise ValueError(f"estimate {estimate!r}: must be one of {ESTIMATES}")
    if not views:
        raise ValueError("refine_extrinsic: no frames")
    bounds = search_bounds(max_translation_m, max_rotation_deg)
    held = viewing_axis(views[0].T_start) if hold_viewing_axis and estimate == "all" else None
    moves = np.array([estimate == "all" and i != held for i in range(3)] + [True] * 3)
    evaluations = [0]
    wide_search = wide_search and len(views) >= WIDE_MIN_FRAMES  # on fewer its score misleads it
    done = [0, sum(len(b.search) + len(b.finish) for b in schedule) + 2 + int(wide_search)]

    def tick(step: str, advance: int = 1) -> None:
        done[0] += advance
        if progress is not None:
            progress(done[0], max(done), step)

    def one_pass(stage: Stage, free: np.ndarray, p: np.ndarray) -> np.ndarray:
        starts = [p]
        cells = _grid_cells(stage, free)
        if len(cells):  # poses degrees (or centimetres) apart: scored on the points in view under all
            objective = stage_objective(views, stage, bins, measure, box_corners(p, np.abs(cells).max(0)))
            starts = _grid_starts(objective, p, cells, GRID_STARTS)
            evaluations[0] += objective.evaluations
        # Powell moves a little at a time, so the set changes little from step to step: all points
        objective = stage_objective(views, stage, bins, measure)
        ends = [powell(objective, q, free, stage, bounds) for q in starts]
        evaluations[0] += objective.evaluations
        if len(ends) == 1:
            return ends[0]
        judge = stage_objective(views, stage, bins, measure, np.stack(ends))
        evaluations[0] += judge.evaluations
        return min(ends, key=judge)

    def run(stages: Sequence[Stage], p: np.ndarray) -> np.ndarray:
        for stage in stages:
            size = "full" if stage.level == 0 else f"1/{2**stage.level}"
            what = f"{'rotation + translation' if stage.translation else 'rotation'}, {size}-size image"
            tick(what, advance=0)  # what runs now: one stage can take minutes
            free = moves & np.array([stage.translation] * 3 + [True] * 3)
            for _ in range(stage.repeat):  # re-centred on its end while it ends far from where it began
                q = one_pass(stage, free, p)
                far = _moved_far(stage, free, p, q)
                p = q
                if not far:
                    break
            logger.info("level %d: p = %s", stage.level, p.round(5))
            tick(what)
        return p

    # every branch runs to its end; the arbiter scores the complete results (a finish may move far)
    found = [run(branch.finish, run(branch.search, np.zeros(6))) for branch in schedule]
    judge = stage_objective(views, arbiter, bins, measure, np.stack(found))
    names = [b.name for b in schedule]
    arbitration = choose(found, [judge(p) for p in found], names, start_range)
    best = arbitration.winner
    logger.info("branches %s scored %s (within the start range: %s): %s wins, %s", names,
                np.round(arbitration.scores, 5), arbitration.in_range, names[best], arbitration.reason)  # fmt: skip
    tick(f"{schedule[best].name} branch chosen")
    p = found[best]
    evaluations = evaluations[0] + judge.evaluations
    wide = None
    if wide_search:
        tick("wider search of the arbiter's score, full-size image", advance=0)
        p, wide = search_wider(views, p, bins, measure, bounds, start_range)
        evaluations += wide.evaluations
        logger.info("wider search: scores %s, %s", np.round(wide.scores, 5),
                    "replaced the result" if wide.replaced else "kept the result")  # fmt: skip
        tick("wider search of the arbiter's score")
    final = stage_objective(views, (schedule[best].search + schedule[best].finish)[-1], bins, measure)
    tick("per-axis confidence", advance=0)
    confidence = axis_confidence(final, p, moves)
    tick("per-axis confidence")
    evaluations += final.evaluations
    if held is not None:
        confidence.warnings.insert(
            0,
            f"{AXES[held]} (the LiDAR axis along the camera's viewing direction) was held at the start: "
            "a shift along the line of sight barely moves distant points in the image, so neither term "
            "can fix it; measure it (tape, CAD), or pass hold_viewing_axis=False",
        )
    if arbitration.warning:
        confidence.warnings.insert(0, arbitration.warning)
    if wide is not None and wide.translation_reset:
        confidence.warnings.append(
            f"the wider search moved the rotation {wide.moved_deg:.1f} deg from the {schedule[best].name} branch's "
            "result, so the translation fitted with that rotation was set back to the start's"
        )
    D = correction_matrix(p)
    return DirectResult(
        T=views[0].T_start @ D,
        correction=D,
        parameters=np.concatenate([p[:3], np.rad2deg(p[3:])]),
        objective_start=final(np.zeros(6)),
        objective_final=final(p),
        measure=measure,
        estimate=estimate,
        confidence=confidence,
        frames=len(views),
        points=int(sum(len(v.points) for v in views)),
        evaluations=evaluations,
        warnings=list(confidence.warnings),
        branch=schedule[best].name,
        branches={n: np.concatenate([q[:3], np.rad2deg(q[3:])]) for n, q in zip(names, found)},
        arbitration=arbitration,
        wide_search=wide,
    )


def refine_extrinsic(
    frames: Sequence[Frame],
    T_start: np.ndarray | Sequence[np.ndarray],
    estimate: str = "all",
    measure: str = "nid",
    bins: int = 32,
    schedule: Sequence[Branch] = DEFAULT_SCHEDULE,
    hold_viewing_axis: bool = True,
    start_range: tuple[float, float] | None = START_RANGE,
    wide_search: bool = True,
) -> DirectResult:
    """Refine a LiDAR-camera extrinsic by maximising the agreement of LiDAR intensity and grey level.

    Args:
        frames: the frames (all of one rig).
        T_start: ``(4, 4)`` the extrinsic to start from, or one per frame.
        estimate: ``"all"`` (rotation and translation; the translation along the camera's viewing
            direction is held at the start unless ``hold_viewing_axis=False``, see
            :func:`refine_views`) or ``"rotation"`` (the start's translation is kept).
        measure: ``"nid"`` (normalised information distance) or ``"mi"`` (mutual information).
        bins: histogram bins per variable.
        schedule: the branches (each a coarse-to-fine rotation search and the stages that finish it);
            the better result by :data:`ARBITER` wins.
        hold_viewing_axis: with ``estimate="all"``, keep the start's translation along the LiDAR
            axis that points where the camera looks (it is barely observable; see the warning).
        start_range: ``(m, deg)`` per axis, the farthest the start may be off: a branch whose result moved
            beyond it is set aside while another stays inside (None: the score alone decides).
        wide_search: search the arbiter's score over +-4 degrees of rotation around the chosen result
            (:mod:`~dxq_lightning.calibration.direct.wide_search`; about a minute or two on 15-20 frames).

    Raises:
        DirectInputError: a frame has no points in view, a constant image or constant intensities.
    """
    starts = [np.asarray(T_start, dtype=np.float64)] * len(frames) if np.ndim(T_start) == 2 else list(T_start)
    if len(starts) != len(frames):
        raise ValueError(f"T_start: {len(starts)} extrinsics for {len(frames)} frames")
    levels = pyramid_levels(schedule)
    views = [prepare_view(f, T, levels) for f, T in zip(frames, starts)]
    return refine_views(
        views, estimate, measure, bins, schedule, hold_viewing_axis=hold_viewing_axis, start_range=start_range,
        wide_search=wide_search,
    )
