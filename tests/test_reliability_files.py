"""Hostile files are refused quickly, before anything large is allocated, naming the file.

YAML alias bombs and deep nesting (calib.yaml, ``--initial``, ``--config``), ``.npy`` headers and
sparse ``.bin`` files claiming huge sizes, PCD headers that lie (``COUNT 0``, negative sizes,
``POINTS`` the data cannot hold), PCL's ``binary_compressed`` PCD (read: checked against a
hand-built LZF block), absurd intrinsics and distortion. Then hypothesis throws random bytes and
random documents at each reader: the only error any of them may raise is a ``DataError``.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from cli_helpers import synthetic_data, tiny_config, write_config
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dxq_lightning.calibration.extrinsic_io import read_extrinsic
from dxq_lightning.cli import main
from dxq_lightning.data.errors import DataError
from dxq_lightning.data.folder import read_rig_calibration
from dxq_lightning.data.io import read_velodyne_bin
from dxq_lightning.data.point_files import lzf_decompress, read_pcd, read_points
from dxq_lightning.safe_yaml import load_yaml_text

K_GOOD = [[700.0, 0.0, 620.0], [0.0, 700.0, 187.0], [0.0, 0.0, 1.0]]
T_GOOD = np.eye(4).tolist()


def _bomb(levels: int = 9, width: int = 9) -> str:
    text, previous = 'a0: &a0 ["lol"]\n', "a0"
    for level in range(1, levels + 1):
        text += f"a{level}: &a{level} [{', '.join([f'*{previous}'] * width)}]\n"
        previous = f"a{level}"
    return text


def _quick(function, *args):
    start = time.perf_counter()
    with pytest.raises(DataError) as info:
        function(*args)
    assert time.perf_counter() - start < 5
    return str(info.value)


# -- YAML and JSON -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "problem"),
    [(_bomb(), "expands to more than"), ("k: " + "[" * 5000 + "]" * 5000, "nest"),
     ("x: " + "{a: " * 100 + "1" + "}" * 100, "nested deeper than")],
)  # fmt: skip
def test_calib_yaml_bombs_and_nesting_are_refused_quickly(tmp_path, text, problem):
    path = tmp_path / "calib.yaml"
    path.write_text(text)
    message = _quick(read_rig_calibration, path)
    assert message.startswith(str(path)) and problem in message


@pytest.mark.parametrize(
    ("name", "text"), [("start.yaml", _bomb()), ("start.json", "[" * 100000 + "]" * 100000)]
)
def test_initial_bombs_and_nesting_are_refused_quickly(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    assert _quick(read_extrinsic, path).startswith(str(path))


def test_a_config_bomb_is_one_line(tmp_path, capsys):
    good = write_config(tmp_path / "good.yaml", tiny_config(tmp_path / "run", synthetic_data()))
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(_bomb())
    start = time.perf_counter()
    assert main(["fit", "--config", str(good), "--config", str(bomb)]) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert str(bomb) in line and "--config" in line and time.perf_counter() - start < 10


def test_anchors_within_the_limits_still_load():
    assert load_yaml_text("base: &b {fx: 1}\nleft: *b\nright: *b\n", "x.yaml") == {
        "base": {"fx": 1}, "left": {"fx": 1}, "right": {"fx": 1}
    }  # fmt: skip


# -- sizes claimed by headers ------------------------------------------------------------------
def test_an_npy_header_claiming_terabytes_is_refused(tmp_path):
    path = tmp_path / "scan.npy"
    with path.open("wb") as f:
        np.lib.format.write_array_header_1_0(
            f, {"descr": "<f4", "fortran_order": False, "shape": (10**12, 4)}
        )
        f.write(b"\0" * 64)
    message = _quick(read_points, path)
    assert str(path) in message and "claims" in message


def test_a_sparse_bin_claiming_gigabytes_is_refused(tmp_path):
    path = tmp_path / "scan.bin"
    with path.open("wb") as f:
        f.truncate(2**31 + 16)  # sparse: nothing on disk, 2 GiB claimed
    message = _quick(read_velodyne_bin, path)
    assert str(path) in message and "refused" in message


def _pcd(data: str, fields="x y z", size="4 4 4", type_="F F F", count="1 1 1", points="2") -> str:
    return (f"VERSION .7\nFIELDS {fields}\nSIZE {size}\nTYPE {type_}\nCOUNT {count}\nWIDTH {points}\nHEIGHT 1\n"
            f"POINTS {points}\nDATA {data}\n")  # fmt: skip


@pytest.mark.parametrize(
    ("header", "expected"),
    [(_pcd("binary", count="0 1 1"), "COUNT has 0"), (_pcd("binary", size="-4 4 4"), "SIZE has -4"),
     (_pcd("binary", points="1000000000000"), "POINTS has 1000000000000"), (_pcd("binary", count="a b c"), "COUNT"),
     (_pcd("ascii", points="-3"), "POINTS has -3"), (_pcd("binary", fields="x y z x", size="4 4 4 4",
      type_="F F F F", count="1 1 1 1"), "twice"), (_pcd("binary", points="3"), "need 36")],
)  # fmt: skip
def test_pcd_headers_that_lie_are_one_error_naming_the_file(tmp_path, header, expected):
    path = tmp_path / "scan.pcd"
    path.write_bytes(header.encode() + np.arange(6, dtype="<f4").tobytes())
    message = _quick(read_pcd, path)
    assert message.startswith(str(path)) and expected in message


# -- binary_compressed -------------------------------------------------------------------------
def test_lzf_literals_and_references_by_hand():
    # literal "ab" (control 1), then a reference of length 6 at distance 2 (control 4 << 5, byte 1):
    # the overlapping copy repeats the pattern
    assert lzf_decompress(bytes([1]) + b"ab" + bytes([4 << 5, 1]), 8) == b"abababab"
    # a long reference: length 7 + 3 + 2 = 12 at distance 3 (control 7 << 5, extra length 3, byte 2)
    assert lzf_decompress(bytes([2]) + b"xyz" + bytes([7 << 5, 3, 2]), 15) == b"xyz" * 5
    for corrupt in (bytes([5]) + b"ab", bytes([1 << 5, 9]), bytes([0]) + b"a" + bytes([7 << 5])):
        with pytest.raises(ValueError):
            lzf_decompress(corrupt, 16)


X, Y, Z, I = [1.5, 1.5], [-2.0, 3.0], [10.0, 20.0], [7.0, 9.0]


def _compressed_pcd(path: Path, claimed: int | None = None) -> bytes:
    """Two points, fields one after the other (PCL's layout), compressed by hand: the second x
    repeats the first x's 4 bytes, written as a back reference. Returns the block."""
    soa = np.array(X + Y + Z + I, dtype="<f4").tobytes()  # 32 bytes
    block = bytes([3]) + soa[:4] + bytes([(4 - 2) << 5, 4 - 1]) + bytes([23]) + soa[8:]
    assert lzf_decompress(block, 32) == soa  # the hand-built block is what it claims
    header = _pcd("binary_compressed", "x y z intensity", "4 4 4 4", "F F F F", "1 1 1 1")
    path.write_bytes(header.encode() + struct.pack("<II", len(block), claimed or len(soa)) + block)
    return block


def test_binary_compressed_pcd_reads_a_hand_built_file(tmp_path):
    path = tmp_path / "scan.pcd"
    _compressed_pcd(path)
    np.testing.assert_array_equal(read_pcd(path), np.array([X, Y, Z, I], dtype=np.float32).T)
    _compressed_pcd(path, claimed=999)
    assert "need 32" in _quick(read_pcd, path)


def test_a_compressed_block_beyond_the_bound_is_refused(tmp_path, monkeypatch):
    import dxq_lightning.data.point_files as point_files

    path = tmp_path / "scan.pcd"
    block = _compressed_pcd(path)
    monkeypatch.setattr(point_files, "MAX_COMPRESSED_BYTES", len(block) - 1)
    message = _quick(read_pcd, path)
    assert str(path) in message and f"block of {len(block)} bytes" in message and "convert" in message


# -- intrinsics --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("change", "expected"),
    [(lambda K, D: K[0].__setitem__(0, 1e33), "focal length fx"), (lambda K, D: K[0].__setitem__(2, -1e6), "principal point"),
     (lambda K, D: K[1].__setitem__(1, float("nan")), "non-finite"), (lambda K, D: D.__setitem__(0, 1e9), "distortion")],
)  # fmt: skip
def test_absurd_intrinsics_are_refused_at_reading(tmp_path, change, expected):
    K, D = [row[:] for row in K_GOOD], [0.1, -0.05, 0.0, 0.0]
    change(K, D)
    path = tmp_path / "calib.yaml"
    path.write_text(
        yaml.safe_dump(
            {"image_width": 1242, "image_height": 375, "K": K, "distortion": D, "T_cam_lidar": T_GOOD}
        )
    )
    message = _quick(read_rig_calibration, path)
    assert message.startswith(str(path)) and expected in message


# -- random input ------------------------------------------------------------------------------
FUZZ = settings(
    max_examples=60, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


def _only_data_errors(function, path: Path) -> None:
    try:
        function(path)
    except DataError as err:
        assert str(err).startswith(str(path))


@FUZZ
@given(st.binary(max_size=400), st.sampled_from(["ascii", "binary", "binary_compressed"]),
       st.sampled_from(["1 1 1", "0 1 1", "2 1 1", "1 1"]), st.integers(-3, 40))  # fmt: skip
def test_fuzzed_pcd_files(tmp_path_factory, body, kind, count, points):
    path = tmp_path_factory.mktemp("pcd") / "scan.pcd"
    path.write_bytes(_pcd(kind, count=count, points=str(points)).encode() + body)
    _only_data_errors(read_points, path)


@FUZZ
@given(st.binary(max_size=300), st.sampled_from([".bin", ".npy", ".pcd"]))
def test_fuzzed_point_files(tmp_path_factory, body, suffix):
    path = tmp_path_factory.mktemp("points") / f"scan{suffix}"
    magic = b"\x93NUMPY\x01\x00" if suffix == ".npy" and body[:1] != b"\x00" else b""
    path.write_bytes(magic + body)
    _only_data_errors(read_points, path)


NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64), st.integers(-(10**40), 10**40))
VALUES = st.recursive(
    st.one_of(NUMBERS, st.text(max_size=5), st.booleans(), st.none()),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=4), inner, max_size=4),
    max_leaves=20,
)


@FUZZ
@given(st.fixed_dictionaries({}, optional={
    "image_width": VALUES | st.integers(1, 4000), "image_height": VALUES | st.integers(1, 4000),
    "K": VALUES | st.lists(NUMBERS, min_size=9, max_size=9), "distortion": VALUES,
    "T_cam_lidar": VALUES | st.just(T_GOOD)}))  # fmt: skip
def test_fuzzed_calib_yaml(tmp_path_factory, document):
    path = tmp_path_factory.mktemp("calib") / "calib.yaml"
    path.write_text(yaml.safe_dump(document))
    try:
        calib = read_rig_calibration(path)
    except DataError as err:
        assert str(err).startswith(str(path))
    else:  # what is accepted is a camera: finite, positive focal lengths, principal point inside
        H, W = calib["image_size"]
        assert np.isfinite(calib["K"]).all() and 0 <= calib["K"][0, 2] <= W and calib["K"][0, 0] > 0


@FUZZ
@given(st.text(max_size=200))
def test_fuzzed_yaml_text(text):
    try:
        load_yaml_text(text, "x.yaml")
    except DataError as err:
        assert str(err).startswith("x.yaml")


@pytest.mark.parametrize(
    "option",
    [["--iterations", "1000000000"], ["--frames", "10000000000"], ["--batch_size", "100000"],
     ["--threads", "1000000000"], ["--image_size", "100000", "100000"]],
)  # fmt: skip
def test_count_options_are_bounded(tmp_path, capsys, option):
    from dxq_lightning.cli.calibrate import calibrate_main

    start = time.perf_counter()
    code = calibrate_main(
        ["--method", "mi", "--data", str(tmp_path / "rig"), "--out", str(tmp_path / "out"), *option]
    )
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2 and option[0] in line and time.perf_counter() - start < 5
    assert not (tmp_path / "out").exists()
