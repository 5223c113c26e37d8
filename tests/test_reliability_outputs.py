"""Outputs never destroy inputs or each other: overlapping paths, races, renames, interrupts.

``dxq calibrate --out`` may not be, lie inside or contain ``--data`` or the checkpoint (also
through a symbolic link, also with ``--overwrite``); two runs into the same new ``--out``: one
publishes, the other fails with a message; published folders follow the umask. ``dxq
export-checkpoint`` and ``dxq make-synthetic`` write under a temporary name and rename, so a
failure or a signal leaves nothing that looks complete.
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

import dxq_lightning.safe_files as safe_files
from dxq_lightning.cli.calibrate import calibrate_main
from dxq_lightning.calibration.errors import CalibrateError
from dxq_lightning.calibration.output_folder import OutputFolder
from dxq_lightning.cli import main
from dxq_lightning.cli.make_synthetic import make_synthetic_main


def _last_line(capsys) -> str:
    return capsys.readouterr().err.strip().splitlines()[-1]


def _rig(tmp_path: Path) -> Path:
    rig = tmp_path / "rig"
    (rig / "images").mkdir(parents=True)
    (rig / "images" / "keep.png").write_bytes(b"not an image, but precious")
    return rig


@pytest.mark.parametrize(
    ("out", "relation"),
    [
        ("rig", "is --data"),
        ("rig/results", "lies inside --data"),
        (".", "contains --data"),
        ("link", "is --data"),
    ],
)
def test_out_overlapping_the_data_is_refused_even_with_overwrite(tmp_path, capsys, out, relation):
    rig = _rig(tmp_path)
    (tmp_path / "link").symlink_to(rig)
    target = tmp_path / out
    code = calibrate_main(
        ["--method", "mi", "--data", str(rig), "--out", str(target), "--overwrite", "--no-progress"]
    )
    line = _last_line(capsys)
    assert code == 2 and f"--out {target}" in line and relation in line and str(rig) in line
    assert (rig / "images" / "keep.png").read_bytes() == b"not an image, but precious"


def test_out_containing_the_checkpoint_is_refused(tmp_path, capsys):
    (tmp_path / "models").mkdir()
    ckpt = tmp_path / "models" / "m.ckpt"
    ckpt.write_bytes(b"weights")
    code = calibrate_main(["--ckpt", str(ckpt), "--data", str(tmp_path / "rig"), "--out", str(tmp_path / "models"),
                           "--overwrite"])  # fmt: skip
    line = _last_line(capsys)
    assert code == 2 and "contains --ckpt" in line and ckpt.read_bytes() == b"weights"


def _finish(folder: OutputFolder, content: str) -> list[Path]:
    (folder.staging / "extrinsic.yaml").write_text(content)
    return folder.publish([folder.staging / "extrinsic.yaml"])


def test_of_two_runs_into_one_new_out_the_second_fails_and_the_first_is_kept(tmp_path):
    out = tmp_path / "out"
    first, second = (
        OutputFolder(out, overwrite=False),
        OutputFolder(out, overwrite=False),
    )  # both checked: free
    _finish(first, "first")
    with pytest.raises(CalibrateError, match="another run wrote results there"):
        _finish(second, "second")
    second.discard()
    assert (out / "extrinsic.yaml").read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no staging or old folder left


def test_overwrite_replaces_and_leaves_nothing_hidden(tmp_path):
    out = tmp_path / "out"
    _finish(OutputFolder(out, overwrite=False), "first")
    _finish(OutputFolder(out, overwrite=True), "second")
    assert (out / "extrinsic.yaml").read_text() == "second"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_published_folder_follows_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        [path] = _finish(OutputFolder(tmp_path / "out", overwrite=False), "x")
    finally:
        os.umask(old)
    assert (tmp_path / "out").stat().st_mode & 0o777 == 0o755  # mkdtemp alone gives 0700
    assert path.stat().st_mode & 0o777 == 0o644


@pytest.mark.parametrize("target", ["/dev/null", "fifo"])
def test_a_device_or_pipe_as_out_is_not_called_a_folder(tmp_path, capsys, target):
    if target == "fifo":
        target = str(tmp_path / "fifo")
        os.mkfifo(target)
    code = calibrate_main(["--method", "mi", "--data", str(tmp_path / "rig"), "--out", target])
    line = _last_line(capsys)
    assert code == 2 and target in line and ("device" in line or "pipe" in line) and "not a folder" in line


# -- export-checkpoint -------------------------------------------------------------------------
def test_export_on_a_full_disk_leaves_no_truncated_file(tiny_trained_run, tmp_path, capsys, monkeypatch):
    _, ckpt = tiny_trained_run
    target = tmp_path / "release.ckpt"
    target.write_bytes(b"the previous release")

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(target))

    monkeypatch.setattr(safe_files.os, "fsync", full)
    assert main(["export-checkpoint", str(ckpt), str(target)]) == 2
    line = _last_line(capsys)
    assert "No space left" in line and "left as it was" in line
    assert target.read_bytes() == b"the previous release" and sorted(p.name for p in tmp_path.iterdir()) == [
        "release.ckpt"
    ]


@pytest.mark.parametrize(
    ("problem", "expected"),
    [("--set=pose_solver=os.system", "pose_solver"), ("--set=gate_threshold=[1,", "--set gate_threshold"),
     ("--set=x", "NAME=VALUE"), ("folder", "folder"), ("unwritable", "Permission denied")],
)  # fmt: skip
def test_export_errors_are_one_line(tiny_trained_run, tmp_path, capsys, problem, expected):
    _, ckpt = tiny_trained_run
    target, options = tmp_path / "release.ckpt", []
    if problem == "folder":
        target.mkdir()
    elif problem == "unwritable":
        if os.geteuid() == 0:
            pytest.skip("root writes anywhere")
        (tmp_path / "ro").mkdir(mode=0o555)
        target = tmp_path / "ro" / "release.ckpt"
    else:
        options = [problem]
    assert main(["export-checkpoint", str(ckpt), str(target), *options]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and expected in err and "Traceback" not in err


def test_export_writes_with_the_umask(tiny_trained_run, tmp_path, capsys):
    _, ckpt = tiny_trained_run
    old = os.umask(0o022)
    try:
        assert main(["export-checkpoint", str(ckpt), str(tmp_path / "r.ckpt")]) == 0
    finally:
        os.umask(old)
    assert (tmp_path / "r.ckpt").stat().st_mode & 0o777 == 0o644
    assert torch.load(tmp_path / "r.ckpt", weights_only=True)["state_dict"]


# -- make-synthetic ----------------------------------------------------------------------------
SMALL = ["--frames", "2", "--image-size", "48", "160", "--fov-scan", "--no-shadows"]


def test_make_synthetic_interrupted_leaves_no_data_set(tmp_path, capsys, monkeypatch):
    import dxq_lightning.data.synthetic.writer as writer

    written = []

    def interrupt_after_one(frame, split_dir, stem):
        if written:
            raise KeyboardInterrupt
        written.append(stem)
        real_write(frame, split_dir, stem)

    real_write = writer.write_frame
    monkeypatch.setattr(writer, "write_frame", interrupt_after_one)
    assert make_synthetic_main(["--out", str(tmp_path / "set"), *SMALL]) == 130
    assert "interrupted" in _last_line(capsys) and written == ["000000"]
    assert list(tmp_path.iterdir()) == []  # neither the set nor its staging folder


def test_make_synthetic_overwrite_interrupted_keeps_the_old_set(tmp_path, capsys, monkeypatch):
    import dxq_lightning.data.synthetic.writer as writer

    out = tmp_path / "set"
    assert make_synthetic_main(["--out", str(out), *SMALL]) == 0
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}

    def interrupt(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(writer, "write_frame", interrupt)
    assert make_synthetic_main(["--out", str(out), *SMALL, "--seed", "5", "--overwrite"]) == 130
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    capsys.readouterr()


def test_make_synthetic_sigterm_removes_its_staging_folder(tmp_path):
    """A real signal to a real process: it exits 143 with one line, and leaves no ``.partial-*``."""
    out = tmp_path / "set"
    proc = subprocess.Popen(
        [sys.executable, "-m", "dxq_lightning.cli", "make-synthetic", "--out", str(out), "--frames", "200",
         "--image-size", "48", "160", "--fov-scan", "--no-shadows"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while (
        not any(p.name.startswith(".set.partial-") for p in tmp_path.iterdir())
        and time.monotonic() < deadline
    ):
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "interrupted" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_make_synthetic_bounds_its_counts(tmp_path, capsys):
    for option in (["--frames", "1000000000"], ["--image-size", "100000", "100000"], ["--workers", "100000"]):
        assert make_synthetic_main(["--out", str(tmp_path / "x"), *option]) == 2
        assert option[0][2:].replace("-", "_") in capsys.readouterr().err
