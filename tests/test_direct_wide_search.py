"""The wider search of the arbiter's score around the chosen result (``direct/wide_search.py``).

The failure it mends: on a KITTI-360 start both branches ended in local minima (the gradients branch 3.8 degrees
off in yaw) and the nearer one won. Checked on a closed-form score with two minima (which one it finds, the start
range, ties), on real KITTI-360 frames against their own calibration, and its frame-count gate.
"""

import math

import numpy as np
import pytest
from test_direct_range_overlap import walls_view  # noqa: F401 -- a fixture

from dxq_lightning.calibration.direct import refine, wide_search
from dxq_lightning.calibration.direct.refine import Branch, Stage, refine_views
from dxq_lightning.calibration.direct.views import prepare_view
from dxq_lightning.calibration.direct.wide_search import WIDE_GRID, WIDE_MIN_FRAMES, WideSearch, search_wider
from dxq_lightning.data.sources import SourceConfig, build_source

DEG = math.radians(1.0)
BOUNDS = np.stack([-np.array([0.3] * 3 + [10 * DEG] * 3), np.array([0.3] * 3 + [10 * DEG] * 3)])


class TwoBasins:
    """A score with a deep minimum at ``deep`` and a shallower one (``depth`` higher) at ``shallow`` (rad)."""

    def __init__(self, deep: np.ndarray, shallow: np.ndarray, depth: float = 0.5):
        self.deep, self.shallow, self.depth, self.evaluations = deep, shallow, depth, 0

    def __call__(self, p: np.ndarray) -> float:
        self.evaluations += 1
        r = np.rad2deg(p[3:])
        return float(min(np.sum((r - self.deep) ** 2), self.depth + np.sum((r - self.shallow) ** 2)))


def with_score(monkeypatch, score: TwoBasins) -> None:
    monkeypatch.setattr(wide_search, "stage_objective", lambda *args, **kwargs: score)


def correction(deg) -> np.ndarray:
    return np.concatenate([[0.01, -0.02, 0.0], np.deg2rad(deg)])


def test_it_leaves_a_local_minimum_for_a_deeper_one_a_few_degrees_away(monkeypatch):
    shallow, deep = np.array([0.5, -0.3, 3.0]), np.array([0.8, -0.5, -0.6])  # 3.6 degrees apart in yaw
    with_score(monkeypatch, TwoBasins(deep, shallow))
    p, found = search_wider([], correction(shallow), 32, "nid", BOUNDS, (0.10, 5.0))
    np.testing.assert_allclose(np.rad2deg(p[3:]), deep, atol=0.1)
    # the translation was fitted with a rotation 3.6 degrees off: it goes back to the start's
    np.testing.assert_array_equal(p[:3], [0.0, 0.0, 0.0])
    assert found.translation_reset and found.as_dict()["translation_back_to_start"] is True
    assert found.replaced and found.scores[0] == pytest.approx(0.5) and min(found.scores) < 0.02
    np.testing.assert_allclose(found.before[3:], shallow)
    assert found.moved_deg == pytest.approx(3.6, abs=0.1) and found.as_dict()["moved_deg"] == pytest.approx(found.moved_deg, abs=1e-4)
    assert found.as_dict()["replaced"] is True and len(found.as_dict()["ends"]) == len(found.ends)


def test_a_move_within_a_degree_keeps_the_branch_translation(monkeypatch):
    shallow, deep = np.array([0.5, -0.3, 1.0]), np.array([0.5, -0.3, 0.2])  # 0.8 degree apart in yaw
    with_score(monkeypatch, TwoBasins(deep, shallow, depth=0.2))
    p, found = search_wider([], correction(shallow), 32, "nid", BOUNDS, (0.10, 5.0))
    assert found.replaced and found.moved_deg == pytest.approx(0.8, abs=0.1)
    np.testing.assert_allclose(np.rad2deg(p[3:]), deep, atol=0.1)
    np.testing.assert_array_equal(p[:3], [0.01, -0.02, 0.0])  # held: the branch's rotation was near
    assert not found.translation_reset


def test_a_deeper_minimum_beyond_the_start_range_does_not_win(monkeypatch):
    shallow, deep = np.array([0.0, 0.0, 3.0]), np.array([0.0, 0.0, 6.5])  # 6.5 > 5 x 1.1 degrees
    with_score(monkeypatch, TwoBasins(deep, shallow))
    p, found = search_wider([], correction(shallow), 32, "nid", BOUNDS, (0.10, 5.0))
    np.testing.assert_array_equal(p, correction(shallow))
    assert not found.replaced
    # without the range the deeper minimum wins: the range is what kept it
    p, found = search_wider([], correction(shallow), 32, "nid", BOUNDS, None)
    np.testing.assert_allclose(np.rad2deg(p[3:]), deep, atol=0.1)


def test_the_result_is_kept_when_nothing_scores_better(monkeypatch):
    at = np.array([0.3, 0.2, -0.4])
    with_score(monkeypatch, TwoBasins(at, at + 10.0, depth=5.0))  # one basin: the result's own
    p, found = search_wider([], correction(at), 32, "nid", BOUNDS, (0.10, 5.0))
    np.testing.assert_array_equal(p, correction(at))
    assert not found.replaced and found.scores[0] == pytest.approx(0.0) and found.moved_deg == 0.0


def test_every_grid_cell_is_scored_unless_it_leaves_the_range(monkeypatch):
    made = []  # every objective the search builds; the first is the grid's

    def build(*args, **kwargs):
        made.append(TwoBasins(np.zeros(3), np.full(3, 9.0)))
        return made[-1]

    monkeypatch.setattr(wide_search, "stage_objective", build)
    search_wider([], correction([0.0, 0.0, 0.0]), 32, "nid", BOUNDS, None)
    assert made[0].evaluations == 9**3 and WIDE_GRID.grid_steps * WIDE_GRID.grid_deg == 4.0  # +-4 degrees, as documented
    made.clear()
    search_wider([], correction([0.0, 0.0, 4.0]), 32, "nid", BOUNDS, (0.10, 5.0))
    assert made[0].evaluations == 9**2 * 6  # yaw 4 + {-4 .. 1}: within 5 x 1.1 degrees; 2, 3 and 4 are not


def test_on_real_frames_it_returns_to_the_dataset_calibration_from_a_local_minimum_3_5_degrees_off(data_root):
    # four KITTI-360 sample frames at their own calibration (a hand-checked reference): the search starts 3.5
    # degrees off in yaw and 1 in roll and must end within half a degree of it on every axis
    source = build_source(SourceConfig(kind="kitti360", root=str(data_root / "kitti360"),
                                       sequences=["2013_05_28_drive_unknown_sync"]))  # fmt: skip
    views = [prepare_view(source[i], source[i].T_cam_lidar, 1) for i in (0, 5, 9, 14)]
    start = np.concatenate([np.zeros(3), np.deg2rad([1.0, 0.0, 3.5])])
    p, found = search_wider(views, start, 32, "nid", BOUNDS, (0.10, 5.0))
    assert found.replaced and found.scores[0] > min(found.scores[1:])
    assert np.abs(np.rad2deg(p[3:])).max() < 0.5
    np.testing.assert_array_equal(p[:3], 0.0)


@pytest.mark.parametrize("frames, runs", [(WIDE_MIN_FRAMES - 1, False), (WIDE_MIN_FRAMES, True)])
def test_refine_views_runs_it_on_enough_frames_only(walls_view, monkeypatch, frames, runs):
    calls = []

    def record(views, p, *args):
        calls.append(len(views))
        found = WideSearch(np.zeros(6), np.zeros((0, 6)), [1.0], [], replaced=True)
        return p + np.array([0, 0, 0, 0, 0, DEG]), found

    monkeypatch.setattr(refine, "search_wider", record)
    one = Branch("one", search=(Stage(0, 4, 0.02, 0.5, False, radius=0.01, info_weight=20.0),), finish=())
    result = refine_views([walls_view] * frames, schedule=(one,))
    assert calls == ([frames] if runs else [])
    assert (result.wide_search is not None) == runs
    moved = result.parameters[5] - result.branches["one"][5]
    assert moved == pytest.approx(1.0 if runs else 0.0)
