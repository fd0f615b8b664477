"""What the browser's 3D preview loads: the layer index of the G-code (preview.json) and the placed model (model.stl).

The index lets a viewer fetch the toolpaths a layer range at a time, with HTTP Range requests on the
stored G-code, instead of one huge download: every layer's byte span, height, five-axis component
and table angles. The STL is the mesh the slicer sliced, in part coordinates; its per-triangle
attribute word carries the five-axis component (index + 1, 0 when there is none), so a viewer can
colour the components without a second file.

Both builders are pure: bytes and stage values in, a JSON-ready dict or bytes out.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from pentaslice.geometry.types import FloatArray, Mesh
from pentaslice.toolpaths import Extrusion, Toolpaths

PREVIEW_VERSION = 1

_LAYER_MARK = re.compile(rb"\n;LAYER:(\d+)\n;Z:([^\n]*)\n;HEIGHT:([^\n]*)(?=\n)")
"""The three comment lines the G-code writer opens every layer with (the newline after them is left
unmatched: a layer without moves is followed at once by the next layer's mark, which needs it)."""
_ROLE_MARK = re.compile(rb"\n;TYPE:([^\n]*)")
_KINEMATICS_MARK = re.compile(rb"\n; pentaslice:kinematics (\{[^\n]*\})\n")
_LAYER_COUNT_MARK = re.compile(rb"\n;LAYER_COUNT:(\d+)\n")
FOOTER_MARK = b"\n; estimated printing time (normal mode) = "
"""First line of the summary the writer puts after the end template (PrusaSlicer's wording, which
printer firmwares and hosts read)."""

STL_HEADER = b"Pentaslice model.stl: part coordinates; attribute = component index + 1".ljust(80, b" ")
"""80 bytes that do not start with "solid", so no reader takes the file for ASCII STL."""
STL_TRIANGLE = np.dtype([("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])
"""One binary STL record: 50 bytes, little-endian."""


class TablePose(Protocol):
    """A run of consecutive program layers printed in one table pose (``stages.gcode.ComponentPose``)."""

    @property
    def component(self) -> int: ...
    @property
    def first_layer(self) -> int: ...
    @property
    def layer_count(self) -> int: ...
    @property
    def a_deg(self) -> float: ...
    @property
    def c_deg(self) -> float: ...


class ComponentPiece(Protocol):
    """A five-axis component (``fiveaxis.components.Component``): its place in the tree and its mesh."""

    @property
    def index(self) -> int: ...
    @property
    def parent(self) -> int | None: ...
    @property
    def build_direction(self) -> FloatArray: ...
    @property
    def mesh(self) -> Mesh: ...


@dataclass(frozen=True)
class PreviewMesh:
    """The model as the preview draws it.

    mesh: in part coordinates; attribute: (m,) uint16, one per face of ``mesh``, the STL attribute
    word (component index + 1; 0 for planar jobs).
    """

    mesh: Mesh
    attribute: NDArray[np.uint16]

    def __post_init__(self) -> None:
        attribute = np.ascontiguousarray(self.attribute, dtype=np.uint16)
        if attribute.shape != (len(self.mesh.faces),):
            raise ValueError(f"one attribute per face needed: {len(self.mesh.faces)} faces, shape {attribute.shape}")
        attribute.flags.writeable = False
        object.__setattr__(self, "attribute", attribute)


def planar_preview_mesh(mesh: Mesh) -> PreviewMesh:
    """The placed model of a planar job: every attribute 0."""
    return PreviewMesh(mesh, np.zeros(len(mesh.faces), dtype=np.uint16))


def component_preview_mesh(components: Sequence[ComponentPiece]) -> PreviewMesh:
    """The five-axis part as its component meshes (what the slicer sliced), each face tagged index + 1.

    Neighbouring components share their cut face, so the file holds it twice, once per side: inside
    the solid, where it is never seen.
    """
    if any(c.index + 1 > np.iinfo(np.uint16).max for c in components):
        raise ValueError("an STL attribute word holds component indices up to 65534")
    offsets = np.cumsum([0, *(len(c.mesh.vertices) for c in components)])
    vertices = [np.zeros((0, 3)), *(c.mesh.vertices for c in components)]
    faces = [np.zeros((0, 3), dtype=np.int64), *(c.mesh.faces + offsets[n] for n, c in enumerate(components))]
    attribute = [np.zeros(0, dtype=np.uint16), *(np.full(len(c.mesh.faces), c.index + 1) for c in components)]
    return PreviewMesh(Mesh(np.concatenate(vertices), np.concatenate(faces)), np.concatenate(attribute))


def encode_stl(preview: PreviewMesh) -> bytes:
    """Binary STL bytes of ``preview``: float32 corners and unit normals, the attribute word per triangle."""
    triangles = preview.mesh.triangles
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    # a degenerate (zero-area) face gets the zero normal, which readers recompute or ignore
    normals = np.divide(normals, lengths, out=np.zeros_like(normals), where=lengths > 0.0)
    records = np.empty(len(triangles), dtype=STL_TRIANGLE)
    records["normal"] = normals
    records["vertices"] = triangles
    records["attribute"] = preview.attribute
    return STL_HEADER + np.uint32(len(records)).tobytes() + records.tobytes()


def extrusion_bounds_mm(toolpaths: Toolpaths) -> FloatArray | None:
    """(2, 3) float64 mm, min and max corner of every extrusion point (part coordinates); None without any."""
    lows, highs = [], []
    for plan in toolpaths.layers:
        points = [m.points for m in plan.moves if isinstance(m, Extrusion)]
        if points:
            stacked = np.concatenate(points)
            lows.append(stacked.min(axis=0))
            highs.append(stacked.max(axis=0))
    if not lows:
        return None
    return np.array([np.min(lows, axis=0), np.max(highs, axis=0)])


def layers_end(gcode: bytes, end_lines: Sequence[str]) -> int:
    """Byte offset where the end program starts: the rendered end template ``end_lines``, just before the footer.

    Raises ``ValueError`` when ``gcode`` does not end the way the G-code writer ends a program.
    """
    footer = gcode.rfind(FOOTER_MARK) + 1
    block = "".join(line + "\n" for line in end_lines).encode()
    start = footer - len(block)
    if footer == 0 or start < 0 or gcode[start:footer] != block:
        raise ValueError("the G-code does not end with the printer's end template and the writer's summary")
    return start


def _kinematics(head: bytes) -> dict[str, Any]:
    """The preview's description of the machine, from the ``; pentaslice:kinematics`` header line."""
    found = _KINEMATICS_MARK.search(head)
    if found is None:
        raise ValueError("the G-code header has no '; pentaslice:kinematics' line")
    described = json.loads(found.group(1))
    kind = described.get("type")
    if kind == "xyz":
        return {"kind": "xyz"}
    if kind == "xyzac-trt":
        return {
            "kind": kind,
            "a_axis_point_mm": [float(v) for v in described["a_axis_point"]],
            "c_axis_point_mm": [float(v) for v in described["c_axis_point"]],
            "a_sign": int(described["a_sign"]),
            "c_sign": int(described["c_sign"]),
        }
    raise ValueError(f"the G-code names kinematics {kind!r}, which the preview cannot describe")


def _layer_marks(gcode: bytes, layer_count: int) -> list[re.Match[bytes]]:
    marks = list(_LAYER_MARK.finditer(gcode))
    counted = _LAYER_COUNT_MARK.search(gcode, 0, marks[0].start() + 1 if marks else len(gcode))
    indices = [int(m.group(1)) for m in marks]
    declared = int(counted.group(1)) if counted is not None else None
    if indices != list(range(layer_count)) or declared != layer_count:
        raise ValueError(
            f"the G-code's layer marks ({len(marks)}, LAYER_COUNT {declared}) do not number its"
            f" {layer_count} toolpath layers 0 to {layer_count - 1} in order"
        )
    return marks


def _pose_of_layers(layer_count: int, poses: Sequence[TablePose]) -> list[TablePose | None]:
    by_layer: list[TablePose | None] = [None] * layer_count
    for pose in poses:
        by_layer[pose.first_layer : pose.first_layer + pose.layer_count] = [pose] * pose.layer_count
    return by_layer


def _components(components: Sequence[ComponentPiece], poses: Sequence[TablePose]) -> list[dict[str, Any]]:
    out = []
    for c in components:
        runs = [p for p in poses if p.component == c.index]
        first = runs[0] if runs else None
        out.append(
            {
                "index": c.index,
                "parent": c.parent,
                "build_direction": [round(float(v), 5) for v in c.build_direction],
                "a_deg": None if first is None else round(first.a_deg, 4),
                "c_deg": None if first is None else round(first.c_deg, 4),
                "first_layer": None if first is None else min(p.first_layer for p in runs),
                "last_layer": None if first is None else max(p.first_layer + p.layer_count - 1 for p in runs),
            }
        )
    return out


def gcode_preview(
    gcode: bytes,
    toolpaths: Toolpaths,
    mode: str,
    end_lines: Sequence[str],
    poses: Sequence[TablePose] = (),
    components: Sequence[ComponentPiece] = (),
) -> dict[str, Any]:
    """The preview index (preview.json) of ``gcode``, the exact bytes of the stored program.

    ``toolpaths``: what the program was written from (part coordinates: the bounds come from them,
    so a five-axis program's machine coordinates need no mapping back); ``end_lines``: the rendered
    end template; ``poses``: the table pose of every run of layers (empty on a 3-axis machine);
    ``components``: the five-axis component tree (empty for planar jobs). A layer's ``z_mm`` and
    ``height_mm`` are its ``;Z:`` and ``;HEIGHT:`` marks (machine Z on a table machine); its byte
    span runs from its ``;LAYER:`` line to the next one, the last to the end template. Raises
    ``ValueError`` when the layer marks do not match ``toolpaths``.
    """
    marks = _layer_marks(gcode, len(toolpaths.layers))
    body_end = layers_end(gcode, end_lines)
    starts = [m.start() + 1 for m in marks]
    body_start = starts[0] if starts else body_end
    ends = [*starts[1:], body_end]
    in_components = bool(components)
    by_layer = _pose_of_layers(len(marks), poses)
    layers = []
    for i, (mark, start, end, pose) in enumerate(zip(marks, starts, ends, by_layer, strict=True)):
        layers.append(
            {
                "index": i,
                "z_mm": float(mark.group(2)),
                "height_mm": float(mark.group(3)),
                "start": start,
                "end": end,
                "component": pose.component if pose is not None and in_components else None,
                "a_deg": None if pose is None else round(pose.a_deg, 4),
                "c_deg": None if pose is None else round(pose.c_deg, 4),
            }
        )
    roles = dict.fromkeys(m.group(1).decode() for m in _ROLE_MARK.finditer(gcode, body_start, body_end))
    bounds = extrusion_bounds_mm(toolpaths)
    return {
        "version": PREVIEW_VERSION,
        "mode": mode,
        "gcode_bytes": len(gcode),
        "bounds_mm": None if bounds is None else np.round(bounds, 4).tolist(),
        "kinematics": _kinematics(gcode[:body_start]),
        "roles": list(roles),
        "layers": layers,
        "components": _components(components, poses),
    }


def encode_preview(preview: Mapping[str, Any]) -> bytes:
    """preview.json bytes: compact, since a tall print has thousands of layer entries."""
    return json.dumps(preview, separators=(",", ":")).encode()
