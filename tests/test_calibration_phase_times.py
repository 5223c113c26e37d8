"""``dxq calibrate --verbose``: the wall time of each phase, measured around the real calls."""

import re
import time

import pytest
from test_calibration_cli import base_argv, checkpoint, write_rig  # noqa: F401  (checkpoint: a fixture)

from dxq_lightning.calibration.phase_times import PhaseTimes, phase_line
from dxq_lightning.cli.calibrate import EXIT_FAILED, calibrate_main


def test_a_phase_entered_twice_adds_up_and_a_raising_phase_is_still_timed():
    times = PhaseTimes()
    with times.phase("a"):
        time.sleep(0.02)
    with pytest.raises(RuntimeError), times.phase("b"):
        time.sleep(0.01)
        raise RuntimeError
    with times.phase("a"):
        time.sleep(0.02)
    assert list(times.seconds) == ["a", "b"]
    assert times.seconds["a"] >= 0.04 and times.seconds["b"] >= 0.01
    assert phase_line({"model": 1.0, "rounds": 8.5}) == "model 1.0 s, rounds 8.5 s (total 9.5 s)"


def test_verbose_prints_every_phase_within_the_run_s_wall_time(checkpoint, tmp_path, capsys):  # noqa: F811
    rig = write_rig(tmp_path / "rig", n=2)
    started = time.perf_counter()
    # the fixture's model is untrained: its verdict fails (exit 3), but the run goes to its end
    argv = base_argv(checkpoint, rig, tmp_path / "out", "--overlays", "1", "--verbose")
    assert calibrate_main(argv) in (0, EXIT_FAILED)
    wall = time.perf_counter() - started
    line = [x for x in capsys.readouterr().err.splitlines() if x.startswith("dxq calibrate: time:")]
    assert len(line) == 1
    listed, total = re.fullmatch(r"dxq calibrate: time: (.*) \(total ([0-9.]+) s\)", line[0]).groups()
    phases = {name: float(s) for name, s in re.findall(r"([a-z ]+) ([0-9.]+) s(?:, |$)", listed)}
    for name in ("model", "data", "rounds", "image check", "start check", "outputs", "report"):
        assert name in phases
    total = float(total)
    assert total <= wall + 0.1 and abs(sum(phases.values()) - total) <= 0.05 * len(phases) + 1e-9
    assert calibrate_main(base_argv(checkpoint, rig, tmp_path / "quiet")) in (0, EXIT_FAILED)
    assert "time:" not in capsys.readouterr().err  # without --verbose, nothing
