"""File bytes -> raw vertex and face arrays, one reader per format.

Readers only parse: they check that the file is complete and well formed and leave the geometry
checks (finite, non-empty, volume) to the repair step. Every failure is an InputError or MeshError
naming the file; exceptions from trimesh never escape.
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pentaslice_contracts.errors import InputError, MeshError
from pentaslice_contracts.formats import POINT_CLOUD_FORMATS, SNIFF_BYTES

_STL_RECORD = np.dtype([("normal", "<f4", (3,)), ("corners", "<f4", (3, 3)), ("attribute", "<u2")])
_STL_HEADER_BYTES = 84
_ASCII_VERTEX = re.compile(rb"vertex[ \t]+([^\n\r]*)", re.IGNORECASE)
_3MF_UNIT_TO_MM = {
    "micron": 0.001,
    "millimeter": 1.0,
    "millimeters": 1.0,
    "centimeter": 10.0,
    "inch": 25.4,
    "foot": 304.8,
    "meter": 1000.0,
}


@dataclass(frozen=True)
class RawMesh:
    """What a file holds, before any repair.

    vertices: (n, 3) float32 or float64, in the file's unit. faces: (m, 3) int64 indices into
    vertices, or None for a triangle soup where vertices are the corners of face i at rows
    3i..3i+2 (STL). unit_to_mm: the unit the file declares (3MF), None when the format has none.
    """

    vertices: NDArray[np.floating[Any]]
    faces: NDArray[np.int64] | None
    unit_to_mm: float | None = None

    @property
    def face_count(self) -> int:
        return len(self.vertices) // 3 if self.faces is None else len(self.faces)


def read_mesh(name: str, data: bytes, file_format: str) -> RawMesh:
    """Parse ``data`` (the whole file named ``name``) as ``file_format`` from sniff_format."""
    if file_format == "stl":
        return _read_stl(name, data)
    if file_format in ("obj", "ply", "3mf"):
        return _read_with_trimesh(name, data, file_format)
    if file_format in POINT_CLOUD_FORMATS:
        raise _point_cloud_error(name, file_format)
    raise InputError(f"{name} is not a supported mesh (STL, OBJ, PLY, 3MF): unknown format {file_format!r}")


def _point_cloud_error(name: str, file_format: str) -> MeshError:
    return MeshError(
        f"{name} is a point cloud ({file_format.upper()} with vertices but no faces): point clouds are not"
        " supported for planar slicing yet; mesh it first (e.g. Poisson reconstruction) and export STL"
    )


def _read_stl(name: str, data: bytes) -> RawMesh:
    if _is_ascii_stl(data):
        return _read_ascii_stl(name, data)
    if len(data) < _STL_HEADER_BYTES:
        raise InputError(f"{name} is truncated: a binary STL needs an 84-byte header, the file has {len(data)} bytes")
    declared = int(np.frombuffer(data, dtype="<u4", count=1, offset=80)[0])
    held = (len(data) - _STL_HEADER_BYTES) // _STL_RECORD.itemsize
    if held < declared:
        raise InputError(f"{name} is truncated: expected {declared:,} triangles, found {held:,}")
    records = np.frombuffer(data, dtype=_STL_RECORD, count=declared, offset=_STL_HEADER_BYTES)
    # Keep the file's float32 so duplicate corners can be found from their exact bits.
    corners = np.ascontiguousarray(records["corners"]).reshape(-1, 3)
    return RawMesh(corners, None)


def _is_ascii_stl(data: bytes) -> bool:
    # Many binary STL headers also start with "solid": a size that matches the triangle count
    # decides for binary, as PrusaSlicer does; otherwise require text and a facet keyword.
    if len(data) >= _STL_HEADER_BYTES:
        declared = int.from_bytes(data[80:84], "little")
        if len(data) == _STL_HEADER_BYTES + declared * _STL_RECORD.itemsize:
            return False
    head = data[:SNIFF_BYTES].lower()
    return head.lstrip().startswith(b"solid") and b"\x00" not in head and (b"facet" in head or b"endsolid" in head)


def _read_ascii_stl(name: str, data: bytes) -> RawMesh:
    lowered = data.lower()
    facets = lowered.count(b"endfacet")
    if lowered.rfind(b"endsolid") < lowered.rfind(b"endfacet") or b"endsolid" not in lowered:
        raise InputError(f"{name} is truncated: the ASCII STL stops after {facets:,} facets without 'endsolid'")
    rows = _ASCII_VERTEX.findall(data)
    if len(rows) != 3 * facets:
        raise InputError(f"{name} is malformed: {facets:,} facets hold {len(rows):,} vertices instead of 3 each")
    try:
        numbers = np.fromstring(b" ".join(rows), dtype=np.float64, sep=" ")
    except ValueError:
        raise InputError(f"{name} is malformed: a 'vertex' line holds something other than numbers") from None
    if len(numbers) != 9 * facets:
        raise InputError(f"{name} is malformed: every 'vertex' line must hold exactly 3 coordinates")
    return RawMesh(numbers.reshape(-1, 3), None)


def _read_with_trimesh(name: str, data: bytes, file_format: str) -> RawMesh:
    # Imported here: trimesh costs ~0.2 s of start-up that the common binary-STL path never needs.
    import trimesh

    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=file_format, process=False)
    except Exception as exc:  # trimesh raises anything from KeyError to lxml errors on bad input
        if file_format == "ply" and "length" in str(exc):
            raise InputError(f"{name} is truncated: its PLY data are shorter than the header declares") from None
        raise InputError(f"{name} could not be read as {file_format.upper()}: {_reason(exc)}") from None
    unit_to_mm = _3mf_unit(name, loaded) if file_format == "3mf" else None
    mesh = _single_mesh(name, loaded, file_format)
    if file_format == "ply":
        _check_ply_complete(name, mesh)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    outside = (faces < 0) | (faces >= len(vertices))
    if outside.any():
        index = int(faces[outside][0])
        raise InputError(f"{name} is malformed: a face refers to vertex {index} but there are only {len(vertices):,}")
    return RawMesh(vertices, faces, unit_to_mm)


def _3mf_unit(name: str, loaded: Any) -> float:
    unit = str((getattr(loaded, "metadata", None) or {}).get("units", "millimeter")).lower()
    if unit not in _3MF_UNIT_TO_MM:
        raise InputError(f"{name} declares an unknown 3MF unit {unit!r}")
    return _3MF_UNIT_TO_MM[unit]


def _single_mesh(name: str, loaded: Any, file_format: str) -> Any:
    """One trimesh.Trimesh with faces from whatever trimesh returned (a scene, a point cloud...)."""
    import trimesh

    if isinstance(loaded, trimesh.Scene):
        # dump() applies each instance's transform, as the 3MF build items and OBJ groups intend.
        meshes = [geometry for geometry in loaded.dump() if isinstance(geometry, trimesh.Trimesh)]
        if not meshes:
            raise MeshError(f"{name} contains no triangles")
        loaded = meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)
    if isinstance(loaded, trimesh.PointCloud) or (isinstance(loaded, trimesh.Trimesh) and len(loaded.faces) == 0):
        if len(getattr(loaded, "vertices", ())) > 0:
            raise _point_cloud_error(name, file_format)
        raise MeshError(f"{name} contains no triangles")
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(f"{name} holds no triangle mesh (found {type(loaded).__name__})")
    return loaded


def _check_ply_complete(name: str, loaded: Any) -> None:
    """trimesh reads a cut-short ASCII PLY without complaint; compare the header's counts with the data."""
    elements = (getattr(loaded, "metadata", None) or {}).get("_ply_raw", {})
    for element, content in elements.items():
        declared = int(content.get("length", 0))
        data = content.get("data")
        # ASCII elements hold a dict of columns, binary ones one structured array.
        columns = list(data.values()) if isinstance(data, dict) else [data] if data is not None else []
        found = min((len(column) for column in columns), default=declared)
        if found < declared:
            raise InputError(f"{name} is truncated: expected {declared:,} {element} elements, found {found:,}")


def _reason(exc: Exception) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
