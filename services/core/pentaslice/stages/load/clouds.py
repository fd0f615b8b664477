"""Point-cloud file bytes -> points and optional normals: PLY without faces, XYZ/PTS/TXT/CSV and PCD.

Like ``readers``, these only parse: every failure is an InputError naming the file and the line or
byte where it went wrong. Rows with a non-finite coordinate or normal are dropped and counted;
normals are scaled to unit length. Outliers, density and orientation are ``fiveaxis.normals``' job.
Text is parsed in one vectorised pass; the slow line-by-line search only runs to name a bad line.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.types import FloatArray, PointCloud
from pentaslice.stages.load.pcd import read_pcd
from pentaslice.stages.load.text_tables import TextLines, content_lines, is_number, numeric_table, text_lines
from pentaslice_contracts.errors import InputError, MeshError

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_PLY_ENDIAN = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": "="}
_END_HEADER = re.compile(rb"^end_header[ \t]*\r?\n", re.MULTILINE)
_X_NAMES, _Y_NAMES, _Z_NAMES = ("x",), ("y",), ("z",)
_NORMAL_NAMES = (("nx", "normal_x", "normalx"), ("ny", "normal_y", "normaly"), ("nz", "normal_z", "normalz"))
_FACE_ELEMENTS = ("face", "tristrips")
_UNIT_TOLERANCE = 0.1
"""Columns 4-6 of a headerless XYZ file are normals when every row's length is within this of 1."""


@dataclass(frozen=True)
class RawCloud:
    """What a point-cloud file holds: finite points and, when the file has them, unit normals.

    dropped_non_finite: rows left out because a coordinate or normal was NaN or infinite (PCL's
    organised clouds mark missing samples so). warnings: what the reader decided for the user,
    such as ignoring columns that are not normals.
    """

    cloud: PointCloud
    dropped_non_finite: int = 0
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class _PlyElement:
    name: str
    count: int
    properties: tuple[tuple[str, str], ...]  # (name, numpy type code); list properties have code "list"


def read_point_cloud(name: str, data: bytes, file_format: str) -> RawCloud:
    """Parse ``data`` (the whole file named ``name``) as ``file_format`` ('ply', 'xyz' or 'pcd') from sniff_format.

    PLY: ASCII or binary, the ``vertex`` element's x, y, z and, if present, nx, ny, nz (any numeric
    type; other properties and any face element are ignored: route meshes with
    :func:`ply_is_point_cloud`). XYZ: see :func:`_read_xyz`. PCD: see ``pcd.read_pcd``. Raises
    InputError for files that cannot be read and MeshError for a file that holds no points.
    """
    if file_format == "ply":
        columns = _read_ply(name, data)
    elif file_format == "xyz":
        columns = _read_xyz(name, data)
    elif file_format == "pcd":
        columns = read_pcd(name, data)
    else:
        raise InputError(f"{name} is not a supported point cloud (PLY, XYZ/PTS/TXT/CSV, PCD): format {file_format!r}")
    return _finish(name, *columns)


def ply_is_point_cloud(data: bytes) -> bool:
    """Whether a PLY file's header declares no faces (no face element, or one with 0 items).

    A header that cannot be parsed counts as a mesh, so the mesh reader reports what is wrong.
    """
    try:
        _, elements, _ = _ply_header("", data)
    except InputError:
        return False
    return not any(element.name in _FACE_ELEMENTS and element.count > 0 for element in elements)


def _finish(name: str, points: FloatArray, normals: FloatArray | None, notes: Sequence[str] = ()) -> RawCloud:
    notes = list(notes)
    finite = np.isfinite(points).all(axis=1)
    if normals is not None:
        finite &= np.isfinite(normals).all(axis=1)
    dropped = int(len(points) - np.count_nonzero(finite))
    if dropped:
        points = points[finite]
        normals = None if normals is None else normals[finite]
    if len(points) == 0:
        raise MeshError(f"{name} contains no points" + (f" ({dropped:,} rows are NaN or infinite)" if dropped else ""))
    if normals is not None:
        lengths = np.linalg.norm(normals, axis=1)
        zero = int(np.count_nonzero(lengths < 1e-9))
        if zero:
            notes.append(
                f"{name}: {zero:,} points have zero-length normals, so the file's normals were ignored and"
                " will be estimated from the points."
            )
            normals = None
        else:
            normals = normals / lengths[:, None]
    return RawCloud(PointCloud(points, normals), dropped, tuple(notes))


# --- PLY --------------------------------------------------------------------------------------------


def _ply_header(name: str, data: bytes) -> tuple[str, list[_PlyElement], int]:
    """(format, elements, byte offset of the data) of a PLY file; InputError on a malformed header."""
    end = _END_HEADER.search(data, 0, 1 << 20)
    if not data.startswith(b"ply") or end is None:
        raise InputError(f"{name} is malformed: its PLY header has no 'end_header' line")
    lines = data[: end.start()].decode("ascii", errors="replace").splitlines()
    file_format = ""
    elements: list[_PlyElement] = []
    for number, line in enumerate(lines[1:], start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2 and words[1] in _PLY_ENDIAN:
            file_format = words[1]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append(_PlyElement(words[1], int(words[2]), ()))
        elif words[0] == "property" and elements and (prop := _ply_property(words)) is not None:
            last = elements[-1]
            elements[-1] = _PlyElement(last.name, last.count, (*last.properties, prop))
        else:
            raise InputError(f"{name} is malformed: PLY header line {number} ({line.strip()!r}) is not understood")
    if not file_format:
        raise InputError(f"{name} is malformed: its PLY header has no 'format ascii|binary_little_endian|...' line")
    return file_format, elements, end.end()


def _ply_property(words: list[str]) -> tuple[str, str] | None:
    if len(words) == 5 and words[1] == "list" and words[2] in _PLY_TYPES and words[3] in _PLY_TYPES:
        return words[4], "list"
    if len(words) == 3 and words[1] in _PLY_TYPES:
        return words[2], _PLY_TYPES[words[1]]
    return None


def _read_ply(name: str, data: bytes) -> tuple[FloatArray, FloatArray | None, list[str]]:
    file_format, elements, start = _ply_header(name, data)
    names = [element.name for element in elements]
    if "vertex" not in names:
        raise InputError(f"{name} is malformed: its PLY header declares no 'vertex' element")
    vertex = elements[names.index("vertex")]
    properties = [prop for prop, _ in vertex.properties]
    if any(code == "list" for _, code in vertex.properties) or len(set(properties)) != len(properties):
        raise InputError(f"{name}: its PLY vertex element has a list or repeated property, which clouds cannot have")
    wanted = [_pick(name, properties, options, "PLY vertex property") for options in (_X_NAMES, _Y_NAMES, _Z_NAMES)]
    normal_columns = _optional_normals(properties)
    before = elements[: names.index("vertex")]
    if file_format == "ascii":
        table = _ply_ascii_vertices(name, data, start, sum(element.count for element in before), vertex)
    else:
        table = _ply_binary_vertices(name, data, start, before, vertex, _PLY_ENDIAN[file_format])
    points = table[:, wanted]
    normals = None if normal_columns is None else table[:, normal_columns]
    return points, normals, []


def _pick(name: str, available: Sequence[str], options: Sequence[str], what: str) -> int:
    lowered = [value.lower() for value in available]
    for option in options:
        if option in lowered:
            return lowered.index(option)
    raise InputError(f"{name} is malformed: it has no {what} {options[0]!r} (found {', '.join(available) or 'none'})")


def _optional_normals(available: Sequence[str]) -> list[int] | None:
    lowered = [value.lower() for value in available]
    found = [next((lowered.index(option) for option in options if option in lowered), -1) for options in _NORMAL_NAMES]
    return found if min(found) >= 0 else None


def _ply_ascii_vertices(name: str, data: bytes, start: int, skipped_lines: int, vertex: _PlyElement) -> FloatArray:
    body = text_lines(data[start:], first_number=data[:start].count(b"\n") + 1)
    lines = body.select(slice(skipped_lines, skipped_lines + vertex.count))
    if len(lines) < vertex.count:
        raise InputError(f"{name} is truncated: expected {vertex.count:,} vertex lines, found {len(lines):,}")
    return numeric_table(name, lines, len(vertex.properties))


def _ply_binary_vertices(
    name: str, data: bytes, start: int, before: Sequence[_PlyElement], vertex: _PlyElement, endian: str
) -> FloatArray:
    offset = start
    for element in before:
        if any(code == "list" for _, code in element.properties):
            raise InputError(
                f"{name}: its binary PLY has the list element {element.name!r} before 'vertex', which is not supported"
            )
        offset += element.count * sum(int(code[1]) for _, code in element.properties)
    record = np.dtype([(f"p{index}", endian + code) for index, (_, code) in enumerate(vertex.properties)])
    needed = offset + vertex.count * record.itemsize
    if needed > len(data):
        held = max(0, (len(data) - offset) // record.itemsize)
        raise InputError(
            f"{name} is truncated: {vertex.count:,} vertices of {record.itemsize} bytes need bytes {offset:,} to"
            f" {needed:,}, but the file ends at byte {len(data):,} ({held:,} complete vertices)"
        )
    rows = np.frombuffer(data, dtype=record, count=vertex.count, offset=offset)
    table: FloatArray = np.empty((vertex.count, len(vertex.properties)), dtype=np.float64)
    for index in range(len(vertex.properties)):
        table[:, index] = rows[f"p{index}"]
    return table


# --- XYZ / PTS / TXT / CSV ------------------------------------------------------------------------


def _read_xyz(name: str, data: bytes) -> tuple[FloatArray, FloatArray | None, list[str]]:
    """Columns of a text point list: ``x y z`` or ``x y z nx ny nz``, one point a line.

    Values are separated by whitespace, commas or semicolons (when a file has both semicolons and
    commas, the commas are decimal commas). Blank lines and lines starting with ``#`` or ``//`` are
    skipped; a line holding one integer is a PTS point count (the counts must add up to the rows).
    The first line may be a CSV header naming the columns (x, y, z, nx/normal_x...): then columns
    are taken by name (a CloudCompare ``//X,Y,Z`` header is a comment: its columns are positional).
    Without a header, columns 1-3 are x y z; columns 4-6 are the normal when every row's (4, 5, 6)
    has unit length (+-0.1), and otherwise are attributes such as intensity or colour and ignored
    with a warning; with 4, 5 or more than 6 columns, everything past the first 3 (or 6) is
    ignored. Every data line must hold as many values as the first.
    """
    if b";" in data and b"," in data:
        data = data.replace(b",", b".")
    text = content_lines(data.translate(_SEPARATORS))
    header: list[str] | None = None
    if len(text) and not any(is_number(word) for word in text.lines[0].split()):
        header = [word.strip("\"'").lower() for word in text.lines[0].decode("utf-8", errors="replace").split()]
        text = text.select(slice(1, None))
    text, declared = _drop_count_lines(text)
    table = numeric_table(name, text, None)
    if declared is not None and declared != len(table):
        problem = "is truncated" if declared > len(table) else "is malformed"
        raise InputError(f"{name} {problem}: its PTS count lines declare {declared:,} points, it holds {len(table):,}")
    if table.shape[1] < 3:
        raise InputError(f"{name} is malformed: line {text.numbers[0]} holds {table.shape[1]} values, expected x y z")
    if header is not None:
        return _columns_by_name(name, table, header)
    if table.shape[1] < 6:
        return table[:, :3], None, []
    candidate = table[:, 3:6]
    lengths = np.linalg.norm(candidate, axis=1)
    if np.all(np.abs(lengths[np.isfinite(lengths)] - 1.0) <= _UNIT_TOLERANCE):
        return table[:, :3], candidate, []
    note = f"{name}: columns 4-6 are not unit vectors, so they were read as attributes (not normals) and ignored."
    return table[:, :3], None, [note]


_SEPARATORS = bytes.maketrans(b",;", b"  ")


def _drop_count_lines(text: TextLines) -> tuple[TextLines, int | None]:
    """Remove PTS count lines (a single integer) and return the sum of their counts, None without any."""
    single = [int(index) for index in np.flatnonzero(text.words == 1) if text.lines[index].strip().isdigit()]
    if not single or len(single) == len(text):
        return text, None
    keep = np.ones(len(text), dtype=bool)
    keep[single] = False
    return text.select(np.flatnonzero(keep)), sum(int(text.lines[index]) for index in single)


def _columns_by_name(
    name: str, table: FloatArray, header: list[str]
) -> tuple[FloatArray, FloatArray | None, list[str]]:
    if len(header) != table.shape[1]:
        raise InputError(
            f"{name} is malformed: its header names {len(header)} columns but the data lines hold {table.shape[1]}"
        )
    wanted = [_pick(name, header, options, "column") for options in (_X_NAMES, _Y_NAMES, _Z_NAMES)]
    normal_columns = _optional_normals(header)
    return table[:, wanted], None if normal_columns is None else table[:, normal_columns], []
