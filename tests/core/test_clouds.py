"""Point-cloud readers: PLY, XYZ/PTS/TXT/CSV and PCD round trips, and the errors bad files give."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from numpy.typing import NDArray

from pentaslice.stages.load.clouds import RawCloud, ply_is_point_cloud, read_point_cloud
from pentaslice.stages.load.pcd import lzf_decompress
from pentaslice_contracts.errors import InputError, MeshError

FloatArray = NDArray[np.float64]


def sample(count: int = 50, seed: int = 0) -> tuple[FloatArray, FloatArray]:
    rng = np.random.default_rng(seed)
    points = rng.uniform(-50.0, 50.0, (count, 3))
    normals = rng.normal(size=(count, 3))
    return points, normals / np.linalg.norm(normals, axis=1)[:, None]


def ply(points: FloatArray, normals: FloatArray | None, file_format: str, faces: int | None = 0) -> bytes:
    """A PLY cloud: x, y, z as double, normals as float, an extra uchar; an optional (empty) face element."""
    fields = [("x", "f8", "double"), ("y", "f8", "double"), ("z", "f8", "double")]
    if normals is not None:
        fields += [("nx", "f4", "float"), ("ny", "f4", "float"), ("nz", "f4", "float")]
    fields.append(("red", "u1", "uchar"))
    header = [f"ply\nformat {file_format} 1.0\ncomment made by a test", f"element vertex {len(points)}"]
    header += [f"property {ply_type} {name}" for name, _, ply_type in fields]
    if faces is not None:
        header += [f"element face {faces}", "property list uchar int vertex_indices"]
    text = ("\n".join(header) + "\nend_header\n").encode()
    columns = [points[:, 0], points[:, 1], points[:, 2]]
    if normals is not None:
        columns += [normals[:, 0], normals[:, 1], normals[:, 2]]
    columns.append(np.full(len(points), 200))
    if file_format == "ascii":
        return (
            text + "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in zip(*columns, strict=True)).encode()
        )
    endian = "<" if file_format == "binary_little_endian" else ">"
    records = np.empty(len(points), dtype=[(name, endian + code) for name, code, _ in fields])
    for (name, _, _), column in zip(fields, columns, strict=True):
        records[name] = column
    return text + records.tobytes()


def assert_cloud(raw: RawCloud, points: FloatArray, normals: FloatArray | None, atol: float = 1e-9) -> None:
    np.testing.assert_allclose(raw.cloud.points, points, atol=atol)
    if normals is None:
        assert raw.cloud.normals is None
    else:
        assert raw.cloud.normals is not None
        np.testing.assert_allclose(raw.cloud.normals, normals, atol=1e-6)
    assert raw.dropped_non_finite == 0


# --- PLY --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("file_format", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("with_normals", [True, False])
def test_ply_round_trip(file_format: str, with_normals: bool) -> None:
    points, normals = sample()
    data = ply(points, normals if with_normals else None, file_format)
    assert ply_is_point_cloud(data)
    assert_cloud(read_point_cloud("cloud.ply", data, "ply"), points, normals if with_normals else None)


def test_ply_without_face_element_and_with_an_element_before_the_vertices() -> None:
    points, _ = sample(10)
    data = ply(points, None, "binary_little_endian", faces=None)
    assert ply_is_point_cloud(data)
    header, body = data.split(b"end_header\n")
    camera = header.replace(b"element vertex", b"element camera 1\nproperty float view\nelement vertex")
    raw = read_point_cloud("cloud.ply", camera + b"end_header\n" + struct.pack("<f", 1.5) + body, "ply")
    assert_cloud(raw, points, None)


def test_ply_with_faces_is_a_mesh() -> None:
    points, _ = sample(3)
    assert not ply_is_point_cloud(ply(points, None, "ascii", faces=1))
    assert not ply_is_point_cloud(b"ply\nformat ascii 1.0\nelement vertex 3\n")  # no end_header


def test_truncated_binary_ply_names_the_byte() -> None:
    points, normals = sample(20)
    data = ply(points, normals, "binary_little_endian")[:-7]
    with pytest.raises(
        InputError, match=r"cloud\.ply is truncated: 20 vertices of 37 bytes .* ends at byte .*19 complete"
    ):
        read_point_cloud("cloud.ply", data, "ply")


def test_truncated_ascii_ply() -> None:
    points, _ = sample(20)
    data = ply(points, None, "ascii").rsplit(b"\n", 4)[0]
    with pytest.raises(InputError, match="truncated: expected 20 vertex lines, found 17"):
        read_point_cloud("cloud.ply", data, "ply")


def test_ascii_ply_garbage_names_the_line() -> None:
    points, _ = sample(5)
    lines = ply(points, None, "ascii").split(b"\n")
    header_lines = lines.index(b"end_header") + 1
    lines[header_lines + 2] = b"1.0 2.0 oops 200"
    with pytest.raises(InputError, match=f"line {header_lines + 3} holds 'oops', which is not a number"):
        read_point_cloud("cloud.ply", b"\n".join(lines), "ply")
    lines[header_lines + 2] = b"1.0 2.0 200"
    with pytest.raises(InputError, match=f"line {header_lines + 3} holds 3 values, expected 4"):
        read_point_cloud("cloud.ply", b"\n".join(lines), "ply")


def test_ply_without_z_or_vertices() -> None:
    data = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n"
    with pytest.raises(InputError, match="no PLY vertex property 'z'"):
        read_point_cloud("flat.ply", data, "ply")
    with pytest.raises(InputError, match="declares no 'vertex' element"):
        read_point_cloud("none.ply", b"ply\nformat ascii 1.0\nelement face 0\nend_header\n", "ply")
    with pytest.raises(InputError, match=r"header line 3 .*not understood"):
        read_point_cloud("bad.ply", b"ply\nformat ascii 1.0\nproperty float x\nend_header\n", "ply")


# --- XYZ / PTS / TXT / CSV ------------------------------------------------------------------------


def text_rows(*columns: FloatArray, separator: str = " ") -> str:
    return "".join(separator.join(f"{v:.9f}" for v in row) + "\n" for row in zip(*columns, strict=True))


def test_xyz_three_columns_with_comments_and_blank_lines() -> None:
    points, _ = sample(30)
    data = "# scanner output\n// units: mm\n\n" + text_rows(*points.T)
    assert_cloud(read_point_cloud("scan.xyz", data.encode(), "xyz"), points, None, atol=1e-8)


def test_xyz_six_columns_are_normals_when_unit_length() -> None:
    points, normals = sample(30)
    raw = read_point_cloud("scan.txt", text_rows(*points.T, *normals.T, separator="\t").encode(), "xyz")
    assert_cloud(raw, points, normals, atol=1e-8)


def test_columns_that_are_not_unit_vectors_are_ignored_with_a_warning() -> None:
    points, _ = sample(30)
    rng = np.random.default_rng(1)
    intensity, colours = rng.uniform(0, 1, 30), rng.integers(0, 255, (30, 3)).astype(float)
    raw = read_point_cloud("scan.pts", text_rows(*points.T, intensity, *colours.T).encode(), "xyz")
    assert_cloud(raw, points, None, atol=1e-8)
    assert "columns 4-6 are not unit vectors" in raw.warnings[0]


def test_csv_header_picks_columns_by_name() -> None:
    points, normals = sample(30)
    data = "NX,NY,NZ,x,y,z,intensity\n" + text_rows(*normals.T, *points.T, np.ones(30), separator=",")
    assert_cloud(read_point_cloud("scan.csv", data.encode(), "xyz"), points, normals, atol=1e-8)


def test_semicolons_with_decimal_commas() -> None:
    raw = read_point_cloud("scan.csv", b"x;y;z\n1,5;2,25;-3,0\n4;5;6\n", "xyz")
    np.testing.assert_allclose(raw.cloud.points, [[1.5, 2.25, -3.0], [4, 5, 6]])


def test_pts_count_line() -> None:
    points, _ = sample(30)
    assert_cloud(read_point_cloud("scan.pts", ("30\n" + text_rows(*points.T)).encode(), "xyz"), points, None, 1e-8)
    with pytest.raises(InputError, match="truncated: its PTS count lines declare 40 points, it holds 30"):
        read_point_cloud("scan.pts", ("40\n" + text_rows(*points.T)).encode(), "xyz")


def test_xyz_wrong_column_count_and_garbage_name_the_line() -> None:
    with pytest.raises(InputError, match=r"scan\.xyz is malformed: line 4 holds 2 values, expected 3"):
        read_point_cloud("scan.xyz", b"# a\n1 2 3\n4 5 6\n7 8\n", "xyz")
    with pytest.raises(InputError, match="line 3 holds '5x', which is not a number"):
        read_point_cloud("scan.xyz", b"1 2 3\n\n4 5x 6\n", "xyz")
    with pytest.raises(InputError, match="line 1 holds 'abc', which is not a number"):
        read_point_cloud("scan.xyz", b"1 2 abc\n4 5 6\n", "xyz")  # not a header: it holds numbers
    with pytest.raises(InputError, match="line 1 holds 2 values, expected x y z"):
        read_point_cloud("scan.xyz", b"1 2\n3 4\n", "xyz")


def test_non_finite_rows_are_dropped_and_counted() -> None:
    raw = read_point_cloud("scan.xyz", b"1 2 3\nnan 2 3\n4 inf 6\n7 8 9\n", "xyz")
    np.testing.assert_allclose(raw.cloud.points, [[1, 2, 3], [7, 8, 9]])
    assert raw.dropped_non_finite == 2
    with pytest.raises(MeshError, match=r"contains no points .*2 rows are NaN"):
        read_point_cloud("scan.xyz", b"nan 2 3\n4 inf 6\n", "xyz")


def test_zero_length_normals_are_dropped_with_a_warning() -> None:
    raw = read_point_cloud("scan.csv", b"x,y,z,nx,ny,nz\n1,2,3,0,0,1\n4,5,6,0,0,0\n", "xyz")
    assert raw.cloud.normals is None
    assert "zero-length normals" in raw.warnings[0]


def test_unknown_format() -> None:
    with pytest.raises(InputError, match="not a supported point cloud"):
        read_point_cloud("part.stl", b"solid", "stl")


# --- PCD --------------------------------------------------------------------------------------------

PCD_FIELDS = [("x", "F", 4), ("y", "F", 4), ("z", "F", 4), ("rgb", "U", 4), ("normal_x", "F", 4)]
PCD_FIELDS += [("normal_y", "F", 4), ("normal_z", "F", 4), ("curvature", "F", 8)]


def pcd_header(count: int, data: str, fields: list[tuple[str, str, int]] = PCD_FIELDS) -> bytes:
    return (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(f[0] for f in fields)}\nSIZE {' '.join(str(f[2]) for f in fields)}\n"
        f"TYPE {' '.join(f[1] for f in fields)}\nCOUNT {' '.join('1' for _ in fields)}\n"
        f"WIDTH {count}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {count}\nDATA {data}\n"
    ).encode()


def pcd_columns(points: FloatArray, normals: FloatArray) -> list[NDArray[np.generic]]:
    rgb = np.full(len(points), 0x00FF8000, dtype=np.uint32)
    return [*points.T.astype(np.float32), rgb, *normals.T.astype(np.float32), np.zeros(len(points))]


def pcd_records(points: FloatArray, normals: FloatArray) -> NDArray[np.void]:
    dtype = [(name, f"<{kind.lower()}{size}") for name, kind, size in PCD_FIELDS]
    records = np.empty(len(points), dtype=dtype)
    for (name, _, _), column in zip(PCD_FIELDS, pcd_columns(points, normals), strict=True):
        records[name] = column
    return records


def lzf_literals(raw: bytes) -> bytes:
    """LZF with literal runs only: valid input for any LZF decoder."""
    return b"".join(bytes([len(raw[i : i + 32]) - 1]) + raw[i : i + 32] for i in range(0, len(raw), 32))


def test_pcd_ascii_round_trip() -> None:
    points, normals = sample(25)
    body = text_rows(*points.T, np.full(25, 4.2e6), *normals.T, np.zeros(25))
    raw = read_point_cloud("scan.pcd", pcd_header(25, "ascii") + body.encode(), "pcd")
    assert_cloud(raw, points, normals, atol=1e-8)


def test_pcd_binary_round_trip_drops_nan_points() -> None:
    points, normals = sample(25)
    points[3] = np.nan  # an organised cloud's missing sample
    raw = read_point_cloud("scan.pcd", pcd_header(25, "binary") + pcd_records(points, normals).tobytes(), "pcd")
    keep = np.arange(25) != 3
    np.testing.assert_allclose(raw.cloud.points, points[keep].astype(np.float32), rtol=1e-6)
    assert raw.cloud.normals is not None
    np.testing.assert_allclose(raw.cloud.normals, normals[keep], atol=1e-6)
    assert raw.dropped_non_finite == 1


def test_pcd_binary_compressed_round_trip() -> None:
    points, normals = sample(25)
    blocks = b"".join(np.ascontiguousarray(column).tobytes() for column in pcd_columns(points, normals))
    compressed = lzf_literals(blocks)
    data = pcd_header(25, "binary_compressed") + struct.pack("<II", len(compressed), len(blocks)) + compressed
    raw = read_point_cloud("scan.pcd", data, "pcd")
    np.testing.assert_allclose(raw.cloud.points, points.astype(np.float32), rtol=1e-6)
    assert raw.cloud.normals is not None
    np.testing.assert_allclose(raw.cloud.normals, normals, atol=1e-6)
    with pytest.raises(InputError, match="truncated: its compressed PCD body needs bytes"):
        read_point_cloud("scan.pcd", data[:-10], "pcd")


def test_lzf_back_references_overlap_their_output() -> None:
    # "abc" as literals, then copy 9 bytes from 3 back (length 7 + extra 0 + 2); then "a" + 3 from 1 back.
    assert lzf_decompress("x", bytes([2, 97, 98, 99, 0xE0, 0, 2]), 12) == b"abcabcabcabc"
    assert lzf_decompress("x", bytes([0, 97, 0x20, 0]), 4) == b"aaaa"
    with pytest.raises(InputError, match="corrupt near byte"):
        lzf_decompress("x", bytes([0, 97, 0x20, 5]), 4)  # refers before the start
    with pytest.raises(InputError, match="expands to 4 bytes, not 5"):
        lzf_decompress("x", bytes([0, 97, 0x20, 0]), 5)


def test_pcd_errors() -> None:
    points, normals = sample(25)
    binary = pcd_header(25, "binary") + pcd_records(points, normals).tobytes()
    with pytest.raises(
        InputError, match=r"truncated: 25 PCD points of 36 bytes need bytes .* ends at byte .*24 complete"
    ):
        read_point_cloud("scan.pcd", binary[:-20], "pcd")
    no_z = pcd_header(1, "ascii", [("x", "F", 4), ("y", "F", 4)]) + b"1 2\n"
    with pytest.raises(InputError, match="FIELDS \\(x y\\) have no 'z'"):
        read_point_cloud("scan.pcd", no_z, "pcd")
    ascii_short = pcd_header(3, "ascii", PCD_FIELDS[:3]) + b"1 2 3\n4 5 6\n"
    with pytest.raises(InputError, match="declares 3 points, found 2"):
        read_point_cloud("scan.pcd", ascii_short, "pcd")
    with pytest.raises(InputError, match="no 'DATA ascii"):
        read_point_cloud("scan.pcd", b"VERSION 0.7\nFIELDS x y z\n", "pcd")
    garbled = pcd_header(2, "ascii", PCD_FIELDS[:3]) + b"1 2 3\n4 five 6\n"
    header_lines = pcd_header(2, "ascii", PCD_FIELDS[:3]).count(b"\n")
    with pytest.raises(InputError, match=f"line {header_lines + 2} holds 'five'"):
        read_point_cloud("scan.pcd", garbled, "pcd")
