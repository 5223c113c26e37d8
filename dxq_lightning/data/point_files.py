"""Point cloud files of a rig folder: ``.bin`` (KITTI), ``.npy`` and ``.pcd`` (ascii, binary, binary_compressed).

Every size a file claims (a ``.npy`` header's shape, a PCD's ``POINTS`` and ``COUNT``, a compressed
block's length) is checked against the file's real size before anything is allocated, so a
header claiming terabytes is one ``DataError`` naming the file, not a ``MemoryError``.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from dxq_lightning.data.errors import DataError
from dxq_lightning.data.io import check_file_size, read_velodyne_bin, require_file

__all__ = ["lzf_decompress", "read_pcd", "read_points", "read_points_npy"]

POINT_SUFFIXES = (".bin", ".npy", ".pcd")
INTENSITY_FIELDS = ("intensity", "i", "reflectance")
MAX_COMPRESSED_BYTES = 32 * 2**20
"""Largest ``binary_compressed`` block decompressed (a 128-beam scan compresses to under 10 MB)."""
MAX_HEADER_BYTES = 65536
MAX_FIELD_COUNT = 4096
PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
             ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}  # fmt: skip


def read_points(path: str | Path) -> np.ndarray:
    """Read a point cloud as ``(N, 4)`` float32 ``x, y, z, intensity`` (``.bin``, ``.npy``, ``.pcd``).

    Points with a non-finite coordinate (e.g. the NaNs of an organised cloud) are dropped.

    Raises:
        DataError: unknown suffix or malformed file, naming the file.
    """
    path = require_file(path, "point cloud")
    check_file_size(path, "a point cloud file")
    suffix = path.suffix.lower()
    if suffix == ".bin":
        return read_velodyne_bin(path)
    if suffix == ".npy":
        points = read_points_npy(path)
    elif suffix == ".pcd":
        points = read_pcd(path)
    else:
        raise DataError(path, f"unsupported point cloud format {suffix!r}; use {', '.join(POINT_SUFFIXES)}")
    finite = np.isfinite(points[:, :3]).all(axis=1)
    points = points[finite]
    points[~np.isfinite(points[:, 3]), 3] = 0.0
    return np.ascontiguousarray(points, dtype=np.float32)


def read_points_npy(path: str | Path) -> np.ndarray:
    """A ``.npy`` ``(N, 3)`` or ``(N, 4)`` numeric array as ``(N, 4)`` float32 (intensity 0 if missing).

    The header is read first: its shape must fit the bytes the file has.
    """
    path = Path(path)
    size = check_file_size(path, "a point cloud file")
    readers = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}
    try:
        with path.open("rb") as f:
            version = np.lib.format.read_magic(f)
            if version not in readers:
                raise ValueError(f".npy format version {version} is not supported")
            shape, _, dtype = readers[version](f)
            data_bytes = size - f.tell()
    except (ValueError, OSError, SyntaxError) as err:
        raise DataError(path, f"not a readable .npy array ({err})") from None
    if dtype.kind not in "fiu" or len(shape) != 2 or shape[1] not in (3, 4):
        raise DataError(
            path, f"expected a numeric (N, 3) or (N, 4) array of x, y, z[, intensity], got {shape} {dtype}"
        )
    needed = shape[0] * shape[1] * dtype.itemsize
    if needed != data_bytes:
        raise DataError(
            path, f"the .npy header claims {shape} {dtype} ({needed:,} bytes), the file holds {data_bytes:,}"
        )
    try:
        array = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as err:
        raise DataError(path, f"not a readable .npy array ({err})") from None
    points = np.zeros((array.shape[0], 4), dtype=np.float32)
    points[:, : array.shape[1]] = array
    return points


def lzf_decompress(data: bytes, size: int) -> bytes:
    """Decompress an LZF block (liblzf's format, which PCL's ``binary_compressed`` uses) of ``size`` bytes.

    Each control byte ``c`` starts a literal run of ``c + 1`` bytes when ``c < 32``, else a back
    reference: length ``(c >> 5) + 2`` (7 means "plus the next byte"), distance
    ``((c & 31) << 8) + next byte + 1`` back into the output.

    Raises:
        ValueError: the block is corrupt (a reference before the start, output beyond ``size``).
    """
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        ctrl = data[i]
        i += 1
        if ctrl < 32:
            length = ctrl + 1
            if i + length > n:
                raise ValueError("a literal run goes past the end of the block")
            out += data[i : i + length]
            i += length
        else:
            length = ctrl >> 5
            if length == 7:
                if i >= n:
                    raise ValueError("a back reference is cut off")
                length += data[i]
                i += 1
            if i >= n:
                raise ValueError("a back reference is cut off")
            distance = ((ctrl & 31) << 8) + data[i] + 1
            i += 1
            length += 2
            start = len(out) - distance
            if start < 0:
                raise ValueError("a back reference points before the start of the data")
            if distance >= length:
                out += out[start : start + length]
            else:  # overlapping: the pattern of `distance` bytes repeats
                pattern = bytes(out[start:])
                out += (pattern * (length // distance + 1))[:length]
        if len(out) > size:
            raise ValueError(f"decompresses to more than the {size} bytes its header says")
    if len(out) != size:
        raise ValueError(f"decompresses to {len(out)} bytes, its header says {size}")
    return bytes(out)


def _pcd_header(path: Path, raw: bytes) -> tuple[dict[str, list[str]], int]:
    header: dict[str, list[str]] = {}
    offset = 0
    while True:
        end = raw.find(b"\n", offset, MAX_HEADER_BYTES)
        if end < 0:
            raise DataError(path, "PCD header has no DATA line (not a PCD file?)")
        line = raw[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        header[key.upper()] = values
        if key.upper() == "DATA":
            return header, offset


def _header_ints(path: Path, header: dict[str, list[str]], key: str, low: int, high: int) -> list[int]:
    try:
        values = [int(v) for v in header[key]]
    except ValueError:
        raise DataError(path, f"PCD header {key} {' '.join(header[key])!r}: not whole numbers") from None
    bad = [v for v in values if not low <= v <= high]
    if bad:
        raise DataError(path, f"PCD header {key} has {bad[0]}; each value must be from {low} to {high}")
    return values


def read_pcd(path: str | Path) -> np.ndarray:
    """Read a PCD file (``DATA ascii``, ``binary`` or ``binary_compressed``) as ``(N, 4)`` float32.

    The header's ``FIELDS / SIZE / TYPE / COUNT`` describe each point; ``x y z`` are
    required, the intensity is the first of ``intensity``, ``i``, ``reflectance`` present
    (else 0). ``VIEWPOINT`` is ignored: points are taken in the LiDAR frame as stored.

    Raises:
        DataError: naming the file: a malformed or lying header (``COUNT 0``, negative sizes,
            ``POINTS`` the data cannot hold), missing ``x y z``, or corrupt data.
    """
    path = Path(path)
    size = check_file_size(path, "a point cloud file")
    raw = path.read_bytes()
    header, offset = _pcd_header(path, raw)
    for key in ("FIELDS", "SIZE", "TYPE"):
        if key not in header:
            raise DataError(path, f"PCD header lacks {key}")
    fields = header["FIELDS"]
    header.setdefault("COUNT", ["1"] * len(fields))
    counts = _header_ints(path, header, "COUNT", 1, MAX_FIELD_COUNT)
    sizes, types = _header_ints(path, header, "SIZE", 1, 8), [t.upper() for t in header["TYPE"]]
    if not len(fields) == len(sizes) == len(types) == len(counts):
        raise DataError(path, "PCD header FIELDS, SIZE, TYPE and COUNT have different lengths")
    missing = [f for f in ("x", "y", "z") if f not in fields]
    if missing:
        raise DataError(path, f"PCD has no field(s) {missing} (FIELDS {' '.join(fields)})")
    if "POINTS" not in header:
        if "WIDTH" not in header or "HEIGHT" not in header:
            raise DataError(path, "PCD header lacks a valid POINTS (or WIDTH and HEIGHT)")
        width, height = (_header_ints(path, header, k, 0, size)[0] for k in ("WIDTH", "HEIGHT"))
        header["POINTS"] = [str(width * height)]
    if len(header["POINTS"]) != 1:
        raise DataError(path, "PCD header lacks a valid POINTS (or WIDTH and HEIGHT)")
    n_points = _header_ints(path, header, "POINTS", 0, size)[0]  # each point takes at least a byte
    kind = header["DATA"][0].lower() if header["DATA"] else ""
    intensity_field = next((f for f in INTENSITY_FIELDS if f in fields), None)
    wanted = ["x", "y", "z"] + ([intensity_field] if intensity_field else [])
    if kind == "ascii":
        values = _pcd_ascii(path, raw[offset:], fields, counts, n_points, wanted)
    elif kind in ("binary", "binary_compressed"):
        try:
            layout = [
                (name, "<" + PCD_TYPES[(t, s)], (c,)) for name, t, s, c in zip(fields, types, sizes, counts)
            ]
        except KeyError:
            raise DataError(
                path, f"PCD has an unsupported TYPE/SIZE pair in {list(zip(types, sizes))}"
            ) from None
        if len(set(fields)) != len(fields):
            raise DataError(path, f"PCD header FIELDS names a field twice: {' '.join(fields)}")
        dtype = np.dtype(layout)
        reader = _pcd_binary if kind == "binary" else _pcd_compressed
        values = reader(path, raw, offset, dtype, n_points, wanted)
    else:
        raise DataError(path, f"unknown PCD DATA kind {kind!r} (expected ascii, binary or binary_compressed)")
    points = np.zeros((n_points, 4), dtype=np.float32)
    for column, value in enumerate(values):
        points[:, column] = value
    return points


def _pcd_ascii(path, text: bytes, fields, counts, n_points, wanted) -> list[np.ndarray]:
    columns, start = {}, 0
    for name, count in zip(fields, counts):
        columns[name] = start
        start += count
    try:
        table = np.loadtxt(text.decode("ascii").splitlines(), dtype=np.float64, ndmin=2)
    except (ValueError, UnicodeDecodeError) as err:
        raise DataError(path, f"PCD ascii data is not numeric ({str(err).splitlines()[0]})") from None
    if table.shape[0] != n_points or (n_points and table.shape[1] != start):
        raise DataError(
            path,
            f"PCD ascii data is {table.shape[0]}x{table.shape[1]}, header says {n_points} points of {start} values",
        )
    return [table[:, columns[name]] for name in wanted] if n_points else [np.zeros(0)] * len(wanted)


def _pcd_binary(path, raw: bytes, offset: int, dtype: np.dtype, n_points: int, wanted) -> list[np.ndarray]:
    needed = n_points * dtype.itemsize
    if len(raw) - offset < needed:
        raise DataError(
            path, f"PCD binary data has {len(raw) - offset} bytes, {n_points} points need {needed}"
        )
    records = np.frombuffer(raw, dtype=dtype, count=n_points, offset=offset)
    return [records[name][:, 0].astype(np.float64) for name in wanted]


def _pcd_compressed(
    path, raw: bytes, offset: int, dtype: np.dtype, n_points: int, wanted
) -> list[np.ndarray]:
    """PCL's ``binary_compressed``: two uint32 (compressed, uncompressed size), then one LZF block
    holding the fields one after the other (all points' ``x``, then all ``y`` ...)."""
    if len(raw) - offset < 8:
        raise DataError(path, "PCD binary_compressed data lacks its two size words")
    compressed, uncompressed = struct.unpack_from("<II", raw, offset)
    needed = n_points * dtype.itemsize
    if uncompressed != needed:
        raise DataError(
            path, f"PCD binary_compressed holds {uncompressed} bytes, {n_points} points need {needed}"
        )
    if compressed > len(raw) - offset - 8:
        raise DataError(
            path,
            f"PCD binary_compressed block of {compressed} bytes is cut off ({len(raw) - offset - 8} left)",
        )
    if compressed > MAX_COMPRESSED_BYTES:  # decompressed in Python: bound its time, not only its memory
        raise DataError(
            path,
            f"refused: a binary_compressed block of {compressed:,} bytes (at most {MAX_COMPRESSED_BYTES:,}); "
            "convert it to binary, e.g. `pcl_convert_pcd_ascii_binary in.pcd out.pcd 1`",
        )
    try:
        data = lzf_decompress(raw[offset + 8 : offset + 8 + compressed], uncompressed) if needed else b""
    except ValueError as err:
        raise DataError(path, f"PCD binary_compressed data is corrupt: {err}") from None
    values, start = {}, 0
    for name in dtype.names:
        field = dtype.fields[name][0]
        block = np.frombuffer(data, dtype=field.base, count=n_points * field.shape[0], offset=start)
        values[name] = block.reshape(n_points, field.shape[0])[:, 0].astype(np.float64)
        start += n_points * field.itemsize
    return [values[name] for name in wanted]
