"""Which branch's result wins: first the start range, then the arbiter's score on one point set.

Each branch of the search runs to its end, and the results can lie degrees apart. They are then compared
on the points in view under all of them (:mod:`~dxq_lightning.calibration.direct.overlap`), and poses
10 degrees apart in pitch share only part of the image: on a held-out KITTI raw start the gradients branch
walked about 6 degrees the wrong way in pitch (beyond the +-5 degree start range) and won on that part,
ending 12.8 degrees off. The arbiter's score is also the gradients branch's own objective, so it is no
independent judge of that branch.

The start range is evidence of its own that neither branch optimised: the true correction lies within it
(the method is made for starts within +-10 cm / +-5 degrees per axis), so a result that moved beyond it is
wrong by at least the excess. A branch whose correction leaves the range (with margins for the
method's accuracy, :data:`RANGE_MARGIN` and :data:`TRANSLATION_MARGIN_M`) is set aside while another
branch stays inside; only the results inside it are compared by the score. If every branch left it, the score decides among all and a
warning says the result moved beyond the range.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

START_RANGE = (0.10, 5.0)
"""The starts the method is made for: within +-0.10 m and +-5 degrees of the truth on every axis."""
RANGE_MARGIN = 1.1
"""A rotation counts as outside the range beyond ``RANGE_MARGIN`` times it: a result at the edge of the
range may still be right within the method's rotation accuracy (a few tenths of a degree)."""
TRANSLATION_MARGIN_M = 0.05
"""A translation counts as outside the range beyond the range plus this: the method's height ``z`` is
off by up to 5 cm (the 90th percentile of its error on development cases, the same figure as the
verdict's bias term), so a right rotation found with a translation near the range's edge would
otherwise be set aside. On a KITTI raw start 6.4 cm off in ``z`` the edges branch found the rotation
to 0.27 degrees with ``z`` at 11.1 cm and lost, under a 10 % margin, to a branch 2.7 degrees off."""


@dataclass
class Arbitration:
    """The choice among the branches' results.

    Attributes:
        winner: index of the chosen result.
        scores: the arbiter's score of every result (lower is better), on the points in view under all.
        in_range: whether each result's correction stays within the start range.
        reason: why the winner won, in a sentence.
        warning: set when every result left the start range (the start was farther off than the method
            is made for, or the search failed).
    """

    winner: int
    scores: list[float]
    in_range: list[bool]
    reason: str
    warning: str = ""


def within_start_range(p: np.ndarray, start_range: tuple[float, float] = START_RANGE) -> bool:
    """Whether the correction ``p (6,)`` (m, rad) stays within ``start_range`` (m, deg) on every axis,
    with :data:`TRANSLATION_MARGIN_M` and :data:`RANGE_MARGIN`."""
    limit = np.array(
        [start_range[0] + TRANSLATION_MARGIN_M] * 3 + [np.deg2rad(start_range[1]) * RANGE_MARGIN] * 3
    )
    return bool((np.abs(np.asarray(p, np.float64)) <= limit).all())


def choose(
    found: Sequence[np.ndarray],
    scores: Sequence[float],
    names: Sequence[str],
    start_range: tuple[float, float] | None = START_RANGE,
) -> Arbitration:
    """Pick among the branches' results ``found`` (each ``(6,)``, m and rad) by their ``scores``.

    Results outside ``start_range`` (m, deg; :func:`within_start_range`) are set aside while any result
    stays inside; ``None`` turns the check off. Ties go to the earlier branch.
    """
    if not (len(found) == len(scores) == len(names)) or not len(found):
        raise ValueError(f"choose: {len(found)} results, {len(scores)} scores, {len(names)} names")
    scores = [float(s) for s in scores]
    inside = [True if start_range is None else within_start_range(p, start_range) for p in found]
    candidates = [k for k in range(len(found)) if inside[k]] or list(range(len(found)))
    winner = min(candidates, key=lambda k: scores[k])
    left = [names[k] for k in range(len(found)) if not inside[k]]
    warning = ""
    if not any(inside):
        t, deg = start_range  # type: ignore[misc]  # not None: something was checked
        warning = (
            f"every branch's result moved beyond the start range (+-{100 * t:.0f} cm / +-{deg:g} deg per axis): "
            "the start was farther off than the method is made for, or the search failed; check the overlays"
        )
        reason = "the best score (every branch left the start range)"
    elif left:
        reason = f"the best score among the results within the start range ({', '.join(left)} left it)"
    else:
        reason = "the best score"
    return Arbitration(winner, scores, inside, reason, warning)
