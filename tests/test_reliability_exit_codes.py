"""A data error in ``dxq test`` / ``fit`` exits 2 with one line naming the file, like every other
command; the package's own warnings are one line too."""

from __future__ import annotations

import warnings

from cli_helpers import TINY_SIZE, synthetic_data, tiny_config, write_config

from dxq_lightning.cli import main
from dxq_lightning.cli.warning_lines import one_line_warnings
from dxq_lightning.data.synthetic import SyntheticScenes, write_kitti_object


def test_a_broken_test_frame_exits_2_naming_the_file(tiny_trained_run, tmp_path, capsys):
    _, ckpt = tiny_trained_run
    split = write_kitti_object(
        SyntheticScenes(2, seed=4, image_size=tuple(TINY_SIZE), scan="fov"), tmp_path / "set"
    )
    broken = split / "calib" / "000001.txt"
    broken.write_text("P2: 1 2 3\n")
    data = synthetic_data()
    data["test"] = {"kind": "kitti_object", "root": str(tmp_path / "set")}
    cfg = write_config(tmp_path / "cfg.yaml", tiny_config(tmp_path / "run", data))
    code = main(["test", "--config", str(cfg), "--ckpt_path", str(ckpt)])
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2 and line.startswith("dxq test: error: ") and str(broken) in line


def test_the_packages_warnings_are_one_line(capsys):
    from dxq_lightning.data import io

    passed_on = []

    def python_default(message, category, filename, lineno, file=None, line=None):
        passed_on.append((str(message), filename))

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = python_default
        with one_line_warnings("dxq calibrate"):
            warnings.warn_explicit("scan.bin: dropped 3 points", UserWarning, io.__file__, 10)
            warnings.warn_explicit("someone else's", UserWarning, "/elsewhere/lib.py", 10)
    assert capsys.readouterr().err.splitlines() == ["dxq calibrate: warning: scan.bin: dropped 3 points"]
    assert passed_on == [("someone else's", "/elsewhere/lib.py")]  # shown as Python shows it
