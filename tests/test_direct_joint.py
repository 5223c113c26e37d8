"""The joint finish: a grid over translation and rotation together, and Powell restarted along a valley.

The scene is the two textured walls of ``test_direct_range_overlap`` (a near wall at 4 m over most of the
view, a far one at 30 m) with the LiDAR's origin 8 cm off in y. At the true extrinsic image and intensity
agree exactly. Held at the wrong translation, the rotation absorbs the offset: the yaw that re-aligns the
near wall is ``atan(t / 4 m)`` (the closed-form reference); only moving the translation with the rotation
finds the pose where both walls agree, the parallax between them fixing ``ty``.
"""

import itertools
import math

import numpy as np
import pytest
from test_direct_range_overlap import LATERAL_ERROR_M, NEAR_M, walls_view  # noqa: F401 -- walls_view is a fixture

from dxq_lightning.calibration.direct.refine import Branch, Stage, _grid_cells, _grid_starts, _moved_far, refine_views

TERMS = dict(info_weight=20.0, gradient_weight=1.0)


def search(views, stage: Stage):
    return refine_views(views, schedule=(Branch("one", search=(stage,), finish=()),), hold_viewing_axis=True)


def test_grid_cells_span_the_named_free_axes_in_their_units():
    stage = Stage(0, 1, 0.01, 0.1, True, grid=((1, 0.04, 1), (2, 0.03, 1), (3, 1.0, 2)))
    free = np.array([False, True, False, True, True, True])  # tz held: left out of the grid
    cells = _grid_cells(stage, free)
    expected = {(round(y, 6), round(r, 6)) for y, r in itertools.product((-0.04, 0, 0.04), np.radians([-2, -1, 0, 1, 2]))}
    assert {(round(c[1], 6), round(c[3], 6)) for c in cells} == expected and len(cells) == 15
    np.testing.assert_array_equal(cells[0], 0.0)  # the centre first (it wins ties)
    assert not cells[:, [0, 2, 4, 5]].any()
    assert len(_grid_cells(Stage(0, 1, 0.01, 0.1, False), free)) == 0


def test_grid_starts_pick_non_neighbouring_cells_over_translation_and_rotation():
    # one basin, lowest at (+4 cm, -1 deg), a grid cell
    def objective(p):
        return (100 * p[2] - 4) ** 2 / 16 + (math.degrees(p[3]) + 1) ** 2

    cells = _grid_cells(Stage(0, 1, 0.01, 0.1, True, grid=((2, 0.04, 1), (3, 1.0, 2))), np.ones(6, bool))
    starts = _grid_starts(objective, np.zeros(6), cells, count=2)
    assert starts[0][2] == pytest.approx(0.04) and math.degrees(starts[0][3]) == pytest.approx(-1.0)
    # the second is no neighbour of the first: brute force over the cells more than one step away
    far = [c for c in cells if abs(c[2] - 0.04) > 0.05 or abs(math.degrees(c[3]) + 1) > 1.5]
    assert objective(starts[1]) == pytest.approx(min(objective(c) for c in far))


def test_rotation_alone_absorbs_a_lateral_offset_that_the_joint_search_recovers(walls_view):
    rotation = search([walls_view], Stage(0, 2, 0.02, 0.25, False, grid=((5, 0.5, 3),), radius=3, **TERMS))
    yaw_near = math.degrees(math.atan(LATERAL_ERROR_M / NEAR_M))  # 1.15 degrees: the near wall decides
    assert abs(rotation.parameters[5] - yaw_near) < 0.3 and abs(rotation.parameters[5]) > 0.8
    joint = search([walls_view], Stage(0, 2, 0.02, 0.25, True, grid=((1, 0.04, 2), (5, 0.5, 3)), radius=3,
                                      repeat=2, **TERMS))  # fmt: skip
    # the start's LiDAR origin is 8 cm off in y: the correction is +8 cm in y, no yaw
    assert joint.parameters[1] == pytest.approx(LATERAL_ERROR_M, abs=0.01)
    assert abs(joint.parameters[5]) < 0.1 and np.abs(joint.parameters[3:5]).max() < 0.1
    assert joint.parameters[0] == 0.0  # x is the viewing axis here: held


def test_a_stage_runs_again_only_when_its_pass_ended_outside_its_reach():
    free = np.array([False, True, True, True, True, True])
    grid = Stage(0, 1, 0.02, 0.25, True, grid=((1, 0.04, 1), (3, 1.0, 2)), repeat=2)
    start = np.zeros(6)
    # within one grid step on every gridded axis (4 cm, 1 degree): the grid covered where it went
    assert not _moved_far(grid, free, start, np.array([0, 0.039, 0.05, math.radians(0.99), 0, 0]))
    assert _moved_far(grid, free, start, np.array([0, 0.041, 0, 0, 0, 0]))
    assert _moved_far(grid, free, start, np.array([0, 0, 0, math.radians(1.01), 0, 0]))
    # no grid: beyond half the trust region (radius 4 x 0.25 degree = 1 degree; 4 x 2 cm = 8 cm) on a free axis
    plain = Stage(0, 1, 0.02, 0.25, True, radius=4.0, repeat=2)
    assert not _moved_far(plain, free, start, np.array([0.5, 0.039, 0, math.radians(0.49), 0, 0]))  # x held
    assert _moved_far(plain, free, start, np.array([0, 0.041, 0, 0, 0, 0]))
    assert _moved_far(plain, free, start, np.array([0, 0, 0, 0, 0, math.radians(0.51)]))
