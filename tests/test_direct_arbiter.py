"""The arbiter between the branches: a result that moved beyond the start range does not win on its score.

The failure it guards against: on a held-out KITTI raw start one branch walked about 6 degrees the wrong way
in pitch (beyond the +-5 degree start range), and on the few points in view under both poses the arbiter's
score preferred it. Here the scene is the two walls of ``test_direct_range_overlap`` (the start is 8 cm off in
y, within the range); one branch is made to end 7 degrees off in pitch (its grid objective turned upside
down), and an arbiter turned upside down stands for a score that prefers the wrong pose.
"""

import math

import numpy as np
import pytest
from test_direct_range_overlap import walls_view  # noqa: F401 -- a fixture

from dxq_lightning.calibration.direct.arbiter import (
    RANGE_MARGIN,
    START_RANGE,
    TRANSLATION_MARGIN_M,
    choose,
    within_start_range,
)
from dxq_lightning.calibration.direct import refine
from dxq_lightning.calibration.direct.refine import Branch, Stage, refine_views

DEG = math.radians(1.0)


def test_within_start_range_is_per_axis_with_the_margin():
    limit_deg, limit_m = START_RANGE[1] * RANGE_MARGIN, START_RANGE[0] + TRANSLATION_MARGIN_M
    assert limit_m == pytest.approx(0.15)
    assert within_start_range(np.zeros(6))
    assert within_start_range(np.array([limit_m - 1e-6, -limit_m + 1e-6, 0, 0, (limit_deg - 0.01) * DEG, 0]))
    assert not within_start_range(np.array([0, 0, 0, 0, (limit_deg + 0.01) * DEG, 0]))
    assert not within_start_range(np.array([0, 0, -(limit_m + 1e-3), 0, 0, 0]))
    assert within_start_range(np.array([0.2, 0, 0, 0, 0, 0]), start_range=(0.3, 5.0))
    assert not within_start_range(np.array([0.36, 0, 0, 0, 0, 0]), start_range=(0.3, 5.0))
    # the held-out KITTI raw start: the rotation right, z 4.7 cm beyond the truth's 6.4 cm, is inside
    assert within_start_range(np.array([0.0, -0.0603, 0.1109, -0.83 * DEG, 4.92 * DEG, 1.93 * DEG]))


def test_a_better_score_outside_the_start_range_loses_to_a_result_inside():
    inside, outside = np.array([0, 0.03, 0, 0, 0.5 * DEG, 0]), np.array([0, 0, 0, 0, 6.4 * DEG, 0])
    chosen = choose([inside, outside], [20.10, 20.00], ["edges", "gradients"])
    assert chosen.winner == 0 and chosen.in_range == [True, False]
    assert "gradients left it" in chosen.reason and not chosen.warning
    # without the check the score alone decides: the failure
    assert choose([inside, outside], [20.10, 20.00], ["edges", "gradients"], start_range=None).winner == 1
    # both inside: the better score; ties to the earlier branch
    assert choose([inside, inside * 0.5], [20.1, 20.0], ["a", "b"]).winner == 1
    assert choose([inside, inside], [20.0, 20.0], ["a", "b"]).winner == 0


def test_when_every_result_left_the_range_the_score_decides_and_a_warning_says_so():
    far = [np.array([0, 0, 0, 0, 7 * DEG, 0]), np.array([0, 0, 0.2, 0, 0, 0])]
    chosen = choose(far, [1.0, 0.5], ["a", "b"])
    assert chosen.winner == 1 and chosen.in_range == [False, False]
    assert "beyond the start range" in chosen.warning and "+-10 cm / +-5 deg" in chosen.warning
    with pytest.raises(ValueError, match="2 results, 1 scores"):
        choose(far, [1.0], ["a", "b"])


class Negated:
    """An objective turned upside down: it prefers the pose that matches worst."""

    def __init__(self, objective):
        self.objective = objective

    def __call__(self, p):
        return -self.objective(p)

    @property
    def evaluations(self):
        return self.objective.evaluations


def test_a_branch_that_walked_beyond_the_range_is_set_aside_in_the_search(walls_view, monkeypatch):
    terms = dict(info_weight=20.0, gradient_weight=1.0)
    steady = Branch("steady", search=(Stage(0, 2, 0.02, 0.25, False, grid=((5, 0.5, 3),), radius=3, **terms),),
                    finish=())  # fmt: skip
    # ends on the worst-matching cell of a pitch grid {-7, 0, 7} degrees (Powell barely moves from it)
    wander = Stage(0, 4, 0.02, 1.0, False, grid=((4, 7.0, 1),), radius=0.01, **terms)
    fooled = Stage(0, 2, 0.01, 0.1, False, **terms)  # an arbiter whose score prefers the wrong pose
    upside_down = (wander, fooled)
    real = refine.stage_objective

    def objective(views, stage, *args, **kwargs):
        made = real(views, stage, *args, **kwargs)
        return Negated(made) if any(stage is s for s in upside_down) else made

    monkeypatch.setattr(refine, "stage_objective", objective)
    schedule = (steady, Branch("wanderer", search=(wander,), finish=()))
    failure = refine_views([walls_view], schedule=schedule, arbiter=fooled, start_range=None, wide_search=False)
    assert failure.branch == "wanderer" and abs(abs(failure.parameters[4]) - 7.0) < 0.05  # the failure
    result = refine_views([walls_view], schedule=schedule, arbiter=fooled, wide_search=False)
    assert result.branch == "steady" and np.abs(result.parameters[3:]).max() < 2.0
    assert result.arbitration.in_range == [True, False]
    assert result.arbitration.scores[1] < result.arbitration.scores[0]  # the score alone would pick it
    np.testing.assert_allclose(np.abs(result.branches["wanderer"][4]), 7.0, atol=0.05)
    assert not any("start range" in w for w in result.warnings)
