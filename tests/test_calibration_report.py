"""The ``dxq calibrate`` report on small hand-built frames: depth colours and their colour bar, the
edge view, the zoomed crops, the verdict banner and the method-appropriate text."""

import math

import numpy as np
import pytest
from matplotlib import colormaps

from dxq_lightning.calibration.edge_view import (
    DEPTH_EDGE_RGB,
    IMAGE_EDGE_RGB,
    edge_agreement,
    edge_figure,
    image_edges,
)
from dxq_lightning.calibration.frame_drawing import FrameDrawing
from dxq_lightning.calibration.overlay import depth_bar, depth_overlay, overlay_figure
from dxq_lightning.calibration.report import write_report
from dxq_lightning.calibration.summary import CalibrationSummary, PoseSummary, RoundSummary
from dxq_lightning.calibration.verdict_banner import verdict_banner
from dxq_lightning.calibration.visualize import BAR_HEIGHT, BAR_RAMP_ROWS, DEPTH_COLORMAP, depth_range
from dxq_lightning.calibration.zoom_crops import largest_shift_crops

K = np.array([[50.0, 0.0, 40.0], [0.0, 50.0, 30.0], [0.0, 0.0, 1.0]])
LIDAR_TO_CAMERA = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0, 0, 0, 1.0]])
"""A LiDAR with x forward, y left, z up, at the camera's centre."""


def yawed(T: np.ndarray, deg: float) -> np.ndarray:
    """``T`` with the LiDAR turned by ``deg`` about its z axis (points move sideways in the image)."""
    a = math.radians(deg)
    R = np.eye(4)
    R[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    return T @ R


def turbo_r(fraction: float) -> np.ndarray:
    return np.round(np.asarray(colormaps[DEPTH_COLORMAP](fraction))[:3] * 255).astype(np.uint8)


# -- depth colours and the colour bar ----------------------------------------------------------------
def test_a_point_at_a_known_depth_gets_the_colour_maps_colour_and_the_bar_shows_it():
    image = np.full((60, 80, 3), 90, dtype=np.uint8)
    points = np.array([[5.0, 0.0, 0.0], [2.0, 0.4, 0.2], [20.0, -3.0, 1.0]])  # LiDAR frame, x forward
    drawing = FrameDrawing("hand", image, K, points, LIDAR_TO_CAMERA, LIDAR_TO_CAMERA)
    projection = drawing.project(LIDAR_TO_CAMERA)
    np.testing.assert_allclose(projection.uv[0], [40.0, 30.0])  # on the optical axis: the principal point
    out = depth_overlay(image, projection, vmin=2.0, vmax=20.0)
    expected = turbo_r((math.log(5) - math.log(2)) / (math.log(20) - math.log(2)))  # log scale: 0.398
    np.testing.assert_array_equal(out[30, 40], expected)
    np.testing.assert_array_equal(out[30, 39], expected)  # a 2 x 2 square, no bigger
    np.testing.assert_array_equal(out[30, 42], [90, 90, 90])  # the image itself is not dimmed
    np.testing.assert_array_equal(out[5, 5], [90, 90, 90])
    np.testing.assert_allclose(projection.uv[1:], [[30.0, 25.0], [47.5, 27.5]])
    np.testing.assert_array_equal(out[25, 30], turbo_r(0.0))  # 2 m = vmin: the map's first colour, red
    assert out[25, 30, 0] > 100 and out[25, 30, 2] < 100
    np.testing.assert_array_equal(out[27, 47], turbo_r(1.0))  # 20 m = vmax: its last, blue
    # the colour bar: the column of 5 m on the log scale shows the same colour; ends are vmin and vmax
    bar = depth_bar(201, 2.0, 20.0)
    assert bar.shape == (BAR_HEIGHT, 201, 3)
    column = round(0.39794 * 200)
    row = BAR_RAMP_ROWS.start + 2
    np.testing.assert_allclose(bar[row, column].astype(int), expected.astype(int), atol=6)
    np.testing.assert_array_equal(bar[row, 0], turbo_r(0.0))
    np.testing.assert_array_equal(bar[row, 200], turbo_r(1.0))


def test_the_depth_range_and_the_overlay_panels():
    assert depth_range(np.linspace(3.2, 47.6, 1001)) == (4.0, 47.0)  # 2nd / 98th percentiles: 4.09, 46.7 m
    assert depth_range(np.array([0.3, 0.4])) == (1.0, 2.0)  # never below 1 m (a log scale)
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(4, 30, 500), rng.uniform(-3, 3, 500), rng.uniform(-1, 1, 500)])
    image = np.zeros((60, 80, 3), dtype=np.uint8)
    with_truth = FrameDrawing("a", image, K, points, yawed(LIDAR_TO_CAMERA, 2), LIDAR_TO_CAMERA, LIDAR_TO_CAMERA)
    figure, (vmin, vmax) = overlay_figure(with_truth)
    assert figure.shape == (3 * 60 + BAR_HEIGHT, 80, 3) and 1 <= vmin < vmax
    without = FrameDrawing("a", image, K, points, yawed(LIDAR_TO_CAMERA, 2), LIDAR_TO_CAMERA)
    assert overlay_figure(without)[0].shape == (2 * 60 + BAR_HEIGHT, 80, 3)  # no truth, no truth panel


# -- the edge view ------------------------------------------------------------------------------------
def step_scene():
    """An image dark left of column 40 and bright right of it; a scan whose left half is a wall at 5 m
    in front of a background at 15 m, its edge on the image's optical axis (column 40)."""
    image = np.full((60, 80, 3), 40, dtype=np.uint8)
    image[:, 40:] = 210
    az = np.deg2rad(np.arange(-19.9, 20.0, 0.2))  # azimuth > 0: left of the optical axis
    el = np.deg2rad(np.arange(-5.0, 5.5, 1.0))
    A, E = np.meshgrid(az, el)
    r = np.where(A > 0, 5.0, 15.0)
    points = np.column_stack([(r * np.cos(E) * np.cos(A)).ravel(), (r * np.cos(E) * np.sin(A)).ravel(),
                              (r * np.sin(E)).ravel()])  # fmt: skip
    return image, points


def test_the_edge_view_marks_a_known_image_edge_and_a_known_depth_discontinuity():
    image, points = step_scene()
    edges = image_edges(image)
    assert set(np.flatnonzero(edges.mask.any(axis=0))) <= {39, 40}  # Canny: the step, nowhere else
    assert edges.mask[10:50, 39:41].any(axis=1).all()
    # the result on the truth, the start turned by 10 degrees (about 9 pixels sideways)
    drawing = FrameDrawing("step", image, K, points, yawed(LIDAR_TO_CAMERA, 10), LIDAR_TO_CAMERA)
    figure, agreement = edge_figure(drawing)
    assert agreement["after: the result"] == 1.0 and agreement["before: the start"] == 0.0
    before, after = figure[:60], figure[60:]
    for panel in (before, after):  # the cyan image edge, below the label and the scan's rows (25-35)
        assert (panel == IMAGE_EDGE_RGB).all(axis=2)[:, 39:41].any(axis=1)[38:58].all()
    magenta_columns = lambda panel: np.flatnonzero((panel == DEPTH_EDGE_RGB).all(axis=2).any(axis=0))
    assert set(magenta_columns(after)) <= {38, 39, 40, 41}  # the wall's edge, on the image edge
    assert magenta_columns(after).size and magenta_columns(before).size
    assert np.abs(magenta_columns(before) - 39.5).min() > 5  # the start's: about 9 pixels off it
    assert math.isnan(edge_agreement(edges, np.array([[-50.0, 10.0]])))  # nothing in view: no share


# -- the zoomed crops --------------------------------------------------------------------------------
def test_the_crops_sit_where_the_points_move_most():
    rows, cols = np.meshgrid(np.arange(0, 200, 2.0), np.arange(0, 400, 2.0), indexing="ij")
    before = np.column_stack([cols.ravel(), rows.ravel()])
    shift = np.full(len(before), 1.0)
    in_a = (before[:, 1] >= 100) & (before[:, 1] < 180) & (before[:, 0] >= 280) & (before[:, 0] < 360)
    in_b = (before[:, 1] >= 10) & (before[:, 1] < 90) & (before[:, 0] >= 20) & (before[:, 0] < 100)
    shift[in_a], shift[in_b] = 8.0, 5.0
    after = before + np.column_stack([shift, np.zeros_like(shift)])  # moved right by the shift
    crops = largest_shift_crops(before, after, np.ones(len(before), bool), (200, 400), size=40, count=3)
    assert len(crops) == 3
    a, b, c = crops
    assert a.shift_px == pytest.approx(8.0) and 100 <= a.top and a.top + 40 <= 180
    assert 280 <= a.left <= 320  # its points all from region A, which lands on columns 288-368
    assert b.shift_px == pytest.approx(5.0) and 10 <= b.top and b.top + 40 <= 90 and 20 <= b.left <= 60
    assert c.shift_px < 5.0  # the rest of the image, at least two crop sizes from the others
    assert all(max(abs(p.top - q.top), abs(p.left - q.left)) >= 80 for p, q in ((a, b), (a, c), (b, c)))
    # a window needs points before as well as after: an empty start gives no crop there
    valid = ~in_a
    assert all(not (100 <= k.top < 180 and 280 <= k.left < 360) for k in
               largest_shift_crops(before, after, valid, (200, 400), size=40, count=3))  # fmt: skip


# -- the verdict banner and the method's text --------------------------------------------------------
QUALITY = {
    "verdict": "uncertain",
    "reasons": ["only 2 frames <used>", {"code": "few_frames", "message": "too little evidence"}],
    "uncertainty_95": {"x_cm": 4.25, "y_cm": 1.5, "z_cm": float("inf"), "roll_deg": 0.31, "pitch_deg": 0.2,
                       "yaw_deg": None},
}  # fmt: skip


def test_the_banner_shows_the_verdict_its_reasons_and_the_half_widths():
    banner = verdict_banner(QUALITY)
    assert "Verdict: UNCERTAIN" in banner and "#b26a00" in banner  # amber
    assert "<li>only 2 frames &lt;used&gt;</li>" in banner  # reasons, escaped
    assert "<li>too little evidence <span class='note'>(few_frames)</span></li>" in banner  # code and message
    assert "&plusmn; 4.25" in banner and "&plusmn; 0.31" in banner and "unbounded" in banner and "n/a" in banner
    assert "#2e7d32" in verdict_banner({"verdict": "ok", "reasons": []})  # green
    assert "#c62828" in verdict_banner({"verdict": "failed", "reasons": ["x"]})  # red
    assert verdict_banner(None) == ""


def summary_and_rows(**extra):
    pose = PoseSummary.of(np.eye(4))
    correction = {"translation_m": [0.0, 0.0, 0.0], "rotation_rpy_deg": [0.5, 0.0, 0.0], "angle_deg": 0.5}
    one_round = RoundSummary(round=1, frames_used=1, inliers=1, refused=0, threshold_cm=float("inf"), pose=pose,
                             correction_from_initial=correction, errors={}, skipped=0)  # fmt: skip
    summary = CalibrationSummary(
        command="dxq calibrate ...", checkpoint="none (--method mi)", data_path="rig", kind="folder", camera="camera",
        image_size=[60, 80], methods=["mi"], frames_total=1, frames_used=1, frames_skipped=0, frames_rejected=0,
        frames_refused=0, rounds=[one_round], initial=pose, final=pose, correction=correction, **extra,
    )  # fmt: skip
    rows = [{"round": 1, "index": 0, "frame_id": "000000", "status": "inlier", "kept_points": 400, "weight": 1.0,
             "mean_sigma_px": 1.2, "rms_px": 0.5, "distance_cm": 0.0, "message": ""}]  # fmt: skip
    return summary, rows


def test_the_report_has_the_banner_only_with_a_quality_and_mi_reports_no_sigma(tmp_path):
    image, points = step_scene()
    drawing = FrameDrawing("000000", image, K, points, yawed(LIDAR_TO_CAMERA, 3), LIDAR_TO_CAMERA)
    summary, rows = summary_and_rows()
    html = write_report(tmp_path / "a", summary, rows, [drawing], ["mi"], [("000000", 0.2, 0.9)]).read_text()
    assert "Verdict" not in html and "class='verdict" not in html
    assert "sigma" not in html.lower() and "quality.png" not in html and "error_vs_quality" not in html
    for name in ("overlay_0.png", "edges_0.png", "edge_agreement.png"):
        assert f"figures/{name}" in html and (tmp_path / "a" / "figures" / name).is_file()
    assert "uncertainty_0.png" not in html  # no network, no uncertainty figure

    summary, rows = summary_and_rows(quality=QUALITY)
    html = write_report(tmp_path / "b", summary, rows, [], ["mi"]).read_text()
    assert html.index("Verdict: UNCERTAIN") < html.index("<h2>Result</h2>")  # at the top
    # the model's rounds keep their sigma chart
    html = write_report(tmp_path / "c", summary, rows, [], ["dxq"]).read_text()
    assert "figures/quality.png" in html and "sigma" in html


# -- progress of the direct method ---------------------------------------------------------------------
def test_the_direct_method_reports_its_progress(capsys, monkeypatch):
    import functools

    from dxq_lightning.calibration.direct import calibrate_round
    from dxq_lightning.calibration.direct.refine import Branch, Stage, refine_views
    from dxq_lightning.data.synthetic import SyntheticScenes

    # one cheap stage per branch: this checks the reporting, not the search
    stage = Stage(1, point_step=8, step_m=0.02, step_deg=0.5, translation=False, radius=1.0)
    tiny = (Branch("a", search=(stage,), finish=(stage,)), Branch("b", search=(stage, stage), finish=()))
    frame = SyntheticScenes(1, seed=5, image_size=(64, 208), scan="fov")[0]
    calls = []
    record = functools.partial(refine_views, schedule=tiny)

    def recording(*args, progress=None, **kwargs):
        def both(*a):
            calls.append(a)
            progress(*a)

        return record(*args, progress=both, **kwargs)

    monkeypatch.setattr(calibrate_round, "refine_views", recording)
    calibrate_round.direct_round([frame], [0], lambda i, f: f.T_cam_lidar, "rotation", 10, "synthetic", progress=True)
    err = capsys.readouterr().err
    assert "mi: preparing frames" in err and "mi: search" in err  # tqdm bars on stderr
    done = [c[0] for c in calls]
    assert done[0] == 0 and all(b - a in (0, 1) for a, b in zip(done, done[1:]))  # a start, then its end
    assert calls[0][2] == "rotation, 1/2-size image"  # what runs, shown before it runs
    assert calls[-1][:2] == (done[-1], done[-1]) and calls[-1][2] == "per-axis confidence"
    # 3 search stages, the branch choice, 1 or 0 finishing stages, the confidence; the first total
    # counts the longer finish
    assert done[-1] in (5, 6) and calls[0][1] == 6
    assert all(total >= d for d, total, _ in calls)
