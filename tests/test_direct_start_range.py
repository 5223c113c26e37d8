"""``experiments/direct_start_range.py``: one row per finished start, a run again skips them, the summary
is computed from the file.

The calibration itself is replaced by a stand-in that undoes half of the start's error (so every row's
errors are known: half the start's), on two synthetic frames written in the KITTI object layout; in a replay
the wider search is replaced by one that returns the correction to the truth.
"""

import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from cli_helpers import EXPERIMENTS, load_experiment

from dxq_lightning.calibration.direct import arbiter
from dxq_lightning.data.synthetic import SyntheticScenes, write_kitti_object
from dxq_lightning.geometry import se3_exp, se3_log


@pytest.fixture()
def benchmark(monkeypatch):
    monkeypatch.syspath_prepend(str(EXPERIMENTS))  # it imports peer_table
    module = load_experiment("direct_start_range")
    yield module
    sys.modules.pop("peer_table", None)


def halfway(calls):
    """A stand-in for ``refine_extrinsic``: the correction that undoes half of the start's error."""

    def refine(frames, starts, estimate):
        calls.append(len(frames))
        truth, start = frames[0].T_cam_lidar, starts[0]
        full = np.linalg.inv(start) @ truth  # start @ full == truth
        half = se3_exp(0.5 * se3_log(torch.as_tensor(full)[None]))[0].numpy()
        found = {"edges": np.zeros(6), "gradients": np.zeros(6)}
        choice = arbiter.choose(list(found.values()), [1.0, 2.0], list(found))
        return SimpleNamespace(transforms=lambda Ts: [np.asarray(T) @ half for T in Ts], branch="edges",
                               branches=found, arbitration=choice, parameters=np.zeros(6), wide_search=None)  # fmt: skip

    return refine


def test_rows_are_appended_a_run_again_skips_finished_starts_and_the_summary_reads_the_file(
    benchmark, tmp_path, monkeypatch, capsys
):
    scenes = SyntheticScenes(2, seed=7, image_size=(64, 208), scan="fov")
    write_kitti_object([scenes[i] for i in range(2)], tmp_path / "data" / "kitti_object")
    calls = []
    monkeypatch.setattr("dxq_lightning.calibration.direct.refine_extrinsic", halfway(calls))
    out = tmp_path / "out" / "rows.csv"
    common = ["--data-root", str(tmp_path / "data"), "--datasets", "kitti_object", "--seed", "31", "--csv", str(out)]
    benchmark.main([*common, "--starts", "2"])
    assert calls == [2, 2]
    benchmark.main([*common, "--starts", "3"])  # starts 0 and 1 are in the file: only start 2 runs
    assert calls == [2, 2, 2]
    rows = benchmark.read_rows(out)
    assert [int(r["start"]) for r in rows] == [0, 1, 2] and {r["dataset"] for r in rows} == {"kitti_object"}
    for r in rows:  # about half of the start's error is left (half the twist; the errors are per axis)
        assert r["E_r"] == pytest.approx(0.5 * r["start_E_r"], rel=0.02)
        assert r["E_t"] == pytest.approx(0.5 * r["start_E_t"], rel=0.05)
        assert r["edges_in_range"] == 1 and r["branch"] == "edges"
    capsys.readouterr()
    benchmark.main([*common, "--starts", "3", "--summary-only"])
    printed = capsys.readouterr().out
    E_r = np.array([r["E_r"] for r in rows])
    assert "### kitti_object: 3 starts (seed 31), 2 frames per calibration" in printed
    assert f"| E_r (deg) | {np.median(E_r):.2f} | {np.percentile(E_r, 90):.2f} | {E_r.max():.2f} |" in printed
    assert calls == [2, 2, 2]  # the summary ran nothing


def test_a_file_of_other_columns_is_refused(benchmark, tmp_path):
    out = tmp_path / "rows.csv"
    out.write_text("a,b\n1,2\n")
    with pytest.raises(SystemExit, match="columns differ"):
        benchmark.append_row(out, {"dataset": "kitti_raw", "seed": 1})
    assert out.read_text() == "a,b\n1,2\n"


def as_parameters(D: np.ndarray) -> np.ndarray:
    """``(6,)`` m, rad: the inverse of ``correction_matrix`` (``R = Rz(yaw) Ry(pitch) Rx(roll)``)."""
    R = D[:3, :3]
    roll, pitch, yaw = np.arctan2(R[2, 1], R[2, 2]), -np.arcsin(R[2, 0]), np.arctan2(R[1, 0], R[0, 0])
    return np.concatenate([D[:3, 3], [roll, pitch, yaw]])


def test_a_replay_runs_the_wider_search_from_the_recorded_rows_only(benchmark, tmp_path, monkeypatch):
    from dxq_lightning.calibration.direct import correction_matrix, wide_search

    scenes = SyntheticScenes(2, seed=7, image_size=(64, 208), scan="fov")
    write_kitti_object([scenes[i] for i in range(2)], tmp_path / "data" / "kitti_object")
    calls, searched = [], []
    monkeypatch.setattr("dxq_lightning.calibration.direct.refine_extrinsic", halfway(calls))
    old, new = tmp_path / "old.csv", tmp_path / "new.csv"
    common = ["--data-root", str(tmp_path / "data"), "--datasets", "kitti_object", "--seed", "31"]
    benchmark.main([*common, "--starts", "2", "--csv", str(old)])
    truth = scenes[0].T_cam_lidar
    perturbations = benchmark_perturbations(2, 31)

    def to_truth(views, p, *args):
        searched.append(len(views))
        start = truth @ np.linalg.inv(perturbations[len(searched) - 1])
        q = as_parameters(np.linalg.inv(start) @ truth)
        np.testing.assert_allclose(correction_matrix(q), np.linalg.inv(start) @ truth, atol=1e-9)
        before = np.concatenate([p[:3], np.rad2deg(p[3:])])
        after = np.concatenate([q[:3], np.rad2deg(q[3:])])
        return q, wide_search.WideSearch(before, np.zeros((0, 6)), [1.0], [], replaced=True, after=after)

    monkeypatch.setattr(wide_search, "search_wider", to_truth)
    benchmark.main([*common, "--starts", "3", "--csv", str(new), "--replay", str(old)])
    assert calls == [2, 2] and searched == [2, 2]  # nothing ran in full; start 2 is not in the old file
    rows = benchmark.read_rows(new)
    assert [int(r["start"]) for r in rows] == [0, 1] and all(r["replayed"] == 1 for r in rows)
    for r, o in zip(rows, benchmark.read_rows(old)):
        assert r["E_r"] < 1e-6 and r["E_t"] < 1e-6  # the stand-in's correction reaches the truth
        assert r["start_E_r"] == o["start_E_r"] and r["seconds"] >= o["seconds"] and r["wide_moved_deg"] > 0


def benchmark_perturbations(count: int, seed: int) -> np.ndarray:
    """The benchmark's starts: ``sample_perturbation`` over +-10 cm / +-5 deg from ``seed``."""
    from dxq_lightning.geometry import sample_perturbation

    return sample_perturbation(count, 0.10, 5.0, generator=torch.Generator().manual_seed(seed)).numpy()
