"""Stage outputs as bytes, so stages can run in separate processes and hosts.

Each value is an uncompressed ``.npz`` (numpy arrays plus one JSON ``meta`` entry): fast to write
and read, no pickle (``allow_pickle=False``), so an artifact from the store cannot run code.
"""

from __future__ import annotations

import io
import json
from dataclasses import asdict
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pentaslice.geometry.types import Area, Island, Loop, Mesh, PointCloud
from pentaslice.layers import Layer, LayerStack, SectionRepairs
from pentaslice.model import LoadedModel, LoadedParts, MeshRepairs, ModelPart, PlacedPart
from pentaslice.supports import SupportColumns, SupportPlan, TreeBranches
from pentaslice.toolpaths import Extrusion, LayerPlan, Move, Role, Toolpaths, Travel
from pentaslice_contracts import InputError

FORMAT_VERSION = 1
_ROLES = list(Role)


def _pack(meta: dict[str, Any], **arrays: NDArray[Any]) -> bytes:
    buffer = io.BytesIO()
    meta = {"format_version": FORMAT_VERSION, **meta}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(buffer, allow_pickle=False, **arrays)
    return buffer.getvalue()


def _unpack(data: bytes, kind: str) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
        meta: dict[str, Any] = json.loads(arrays.pop("meta").tobytes())
    except (ValueError, OSError, KeyError, json.JSONDecodeError) as exc:
        raise InputError(f"the {kind} artifact is damaged: {exc}") from None
    if meta.get("kind") != kind or meta.get("format_version") != FORMAT_VERSION:
        found = f"{meta.get('kind')} v{meta.get('format_version')}"
        raise InputError(f"expected a {kind} artifact (v{FORMAT_VERSION}), got {found}")
    return meta, arrays


def encode_model(model: LoadedModel) -> bytes:
    meta = {
        "kind": "model",
        "parts": [asdict(p) for p in model.parts],
        "repairs": asdict(model.repairs),
        "warnings": list(model.warnings),
    }
    cloud = {} if model.cloud is None else {"cloud": _cloud_array(model.cloud)}
    return _pack(meta, vertices=model.mesh.vertices, faces=model.mesh.faces, **cloud)


def decode_model(data: bytes) -> LoadedModel:
    meta, arrays = _unpack(data, "model")
    parts = tuple(
        PlacedPart(
            p["name"],
            p["triangles"],
            tuple(p["offset_mm"]),
            tuple(p["size_mm"]),
            tuple(p.get("rotation_deg", (0.0, 0.0, 0.0))),
        )
        for p in meta["parts"]
    )
    return LoadedModel(
        Mesh(arrays["vertices"], arrays["faces"]),
        parts,
        MeshRepairs(**meta["repairs"]),
        tuple(meta["warnings"]),
        _cloud(arrays.get("cloud")),
    )


_LAYER_AREAS = ("area", "support", "support_interface")
"""The areas of a layer, in the order their kind number in ``loop_kind`` gives."""


def encode_parts(loaded: LoadedParts) -> bytes:
    meta = {
        "kind": "parts",
        "parts": [
            {
                "name": p.name,
                "repairs": asdict(p.repairs),
                "warnings": list(p.warnings),
                "vertices": len(p.mesh.vertices),
            }
            for p in loaded.parts
        ],
    }
    vertices = np.vstack([p.mesh.vertices for p in loaded.parts]) if loaded.parts else np.zeros((0, 3))
    faces = np.vstack([p.mesh.faces for p in loaded.parts]) if loaded.parts else np.zeros((0, 3), np.int64)
    face_counts = np.array([len(p.mesh.faces) for p in loaded.parts], dtype=np.int64)
    clouds = {f"cloud_{k}": _cloud_array(p.cloud) for k, p in enumerate(loaded.parts) if p.cloud is not None}
    return _pack(meta, vertices=vertices, faces=faces, face_counts=face_counts, **clouds)


def _cloud_array(cloud: PointCloud) -> NDArray[np.float64]:
    normals = cloud.normals if cloud.normals is not None else np.full_like(cloud.points, np.nan)
    return np.hstack([cloud.points, normals])


def _cloud(array: NDArray[Any] | None) -> PointCloud | None:
    if array is None:
        return None
    normals = None if np.isnan(array[:, 3:]).any() else array[:, 3:]
    return PointCloud(array[:, :3], normals)


def decode_parts(data: bytes) -> LoadedParts:
    meta, a = _unpack(data, "parts")
    parts = []
    v_start = f_start = 0
    for k, (entry, face_count) in enumerate(zip(meta["parts"], a["face_counts"], strict=True)):
        v_end, f_end = v_start + int(entry["vertices"]), f_start + int(face_count)
        mesh = Mesh(a["vertices"][v_start:v_end], a["faces"][f_start:f_end])
        repairs = MeshRepairs(**entry["repairs"])
        parts.append(ModelPart(entry["name"], mesh, repairs, tuple(entry["warnings"]), _cloud(a.get(f"cloud_{k}"))))
        v_start, f_start = v_end, f_end
    return LoadedParts(tuple(parts))


def encode_supports(plan: SupportPlan) -> bytes:
    c, t = plan.columns, plan.tree
    meta = {
        "kind": "supports",
        "style": plan.style,
        "cell_mm": c.cell_mm,
        "volume_mm3": plan.volume_mm3,
        "contact_mm2": plan.contact_mm2,
        "bridged_mm2": plan.bridged_mm2,
        "warnings": list(plan.warnings),
        "tree_roof_mm": plan.tree_roof_mm,
    }
    return _pack(
        meta,
        origin_xy=c.origin_xy,
        ix=c.ix,
        iy=c.iy,
        bottom_mm=c.bottom_mm,
        top_mm=c.top_mm,
        on_bed=c.on_bed,
        upper=t.upper,
        lower=t.lower,
        upper_radius_mm=t.upper_radius_mm,
        lower_radius_mm=t.lower_radius_mm,
    )


def decode_supports(data: bytes) -> SupportPlan:
    meta, a = _unpack(data, "supports")
    columns = SupportColumns(
        a["origin_xy"], meta["cell_mm"], a["ix"], a["iy"], a["bottom_mm"], a["top_mm"], a["on_bed"]
    )
    tree = TreeBranches(a["upper"], a["lower"], a["upper_radius_mm"], a["lower_radius_mm"])
    return SupportPlan(
        meta["style"],
        columns,
        tree,
        meta["volume_mm3"],
        meta["contact_mm2"],
        meta["bridged_mm2"],
        tuple(meta["warnings"]),
        meta["tree_roof_mm"],
    )


def encode_layers(stack: LayerStack) -> bytes:
    loops = [
        (position, kind, i, loop)
        for position, layer in enumerate(stack.layers)
        for kind, name in enumerate(_LAYER_AREAS)
        for i, isl in enumerate(getattr(layer, name).islands)
        for loop in isl.loops
    ]
    sizes = np.array([len(loop.points) for *_, loop in loops], dtype=np.int64)
    points = np.vstack([loop.points for *_, loop in loops]) if loops else np.zeros((0, 2))
    first_of_island = np.array([k == 0 or loops[k - 1][:3] != loops[k][:3] for k in range(len(loops))], dtype=bool)
    meta = {"kind": "layers", "repairs": asdict(stack.repairs), "warnings": list(stack.warnings)}
    return _pack(
        meta,
        index=np.array([layer.index for layer in stack.layers], dtype=np.int64),
        z_mm=np.array([layer.z_mm for layer in stack.layers]),
        height_mm=np.array([layer.height_mm for layer in stack.layers]),
        loop_layer=np.array([k[0] for k in loops], dtype=np.int64),
        loop_kind=np.array([k[1] for k in loops], dtype=np.int64),
        loop_sizes=sizes,
        loop_starts_island=first_of_island,
        points=points,
    )


def decode_layers(data: bytes) -> LayerStack:
    meta, a = _unpack(data, "layers")
    pieces = np.split(a["points"], np.cumsum(a["loop_sizes"])[:-1]) if len(a["loop_sizes"]) else []
    islands: list[list[list[Island]]] = [[[] for _ in _LAYER_AREAS] for _ in a["z_mm"]]
    current: list[Loop] = []
    owner = (-1, 0)

    def flush() -> None:
        if current:
            islands[owner[0]][owner[1]].append(Island(current[0], tuple(current[1:])))

    for layer, kind, starts, pts in zip(a["loop_layer"], a["loop_kind"], a["loop_starts_island"], pieces, strict=True):
        if starts:
            flush()
            current, owner = [], (int(layer), int(kind))
        current.append(Loop(pts))
    flush()
    layers = tuple(
        Layer(int(index), float(z), float(h), *(Area(tuple(areas)) for areas in islands[i]))
        for i, (index, z, h) in enumerate(zip(a["index"], a["z_mm"], a["height_mm"], strict=True))
    )
    return LayerStack(layers, SectionRepairs(**meta["repairs"]), tuple(meta["warnings"]))


def encode_toolpaths(toolpaths: Toolpaths) -> bytes:
    kinds, layer_of, roles, widths, heights, retract, hop, sizes = [], [], [], [], [], [], [], []
    points: list[NDArray[np.float64]] = []
    axes: list[NDArray[np.float64]] = []
    for plan in toolpaths.layers:
        for move in plan.moves:
            layer_of.append(plan.index)
            if isinstance(move, Extrusion):
                kinds.append(0)
                roles.append(_ROLES.index(move.role))
                widths.append(move.width_mm)
                heights.append(move.height_mm)
                retract.append(False)
                hop.append(0.0)
                sizes.append(len(move.points))
                points.append(move.points)
                axes.append(np.asarray(move.tool_axis, dtype=np.float64))
            else:
                kinds.append(1)
                roles.append(-1)
                widths.append(0.0)
                heights.append(0.0)
                retract.append(move.retract)
                hop.append(move.z_hop_mm)
                sizes.append(1)
                points.append(np.asarray(move.to, dtype=np.float64).reshape(1, 3))
                axes.append(np.array([0.0, 0.0, 1.0]))
    meta = {"kind": "toolpaths", "warnings": list(toolpaths.warnings)}
    return _pack(
        meta,
        layer_index=np.array([p.index for p in toolpaths.layers], dtype=np.int64),
        layer_z_mm=np.array([p.z_mm for p in toolpaths.layers]),
        layer_height_mm=np.array([p.height_mm for p in toolpaths.layers]),
        layer_component=np.array([p.component for p in toolpaths.layers], dtype=np.int64),
        layer_tool_axis=np.array([p.tool_axis for p in toolpaths.layers], dtype=np.float64).reshape(-1, 3),
        move_layer=np.array(layer_of, dtype=np.int64),
        kind=np.array(kinds, dtype=np.int8),
        role=np.array(roles, dtype=np.int8),
        width_mm=np.array(widths),
        height_mm=np.array(heights),
        retract=np.array(retract, dtype=bool),
        z_hop_mm=np.array(hop),
        sizes=np.array(sizes, dtype=np.int64),
        points=np.vstack(points) if points else np.zeros((0, 3)),
        tool_axis=np.vstack(axes) if axes else np.zeros((0, 3)),
    )


def decode_toolpaths(data: bytes) -> Toolpaths:
    meta, a = _unpack(data, "toolpaths")
    pieces = np.split(a["points"], np.cumsum(a["sizes"])[:-1]) if len(a["sizes"]) else []
    per_layer: dict[int, list[Move]] = {int(i): [] for i in a["layer_index"]}
    for k, pts in enumerate(pieces):
        move: Move
        if a["kind"][k] == 0:
            move = Extrusion(
                _ROLES[int(a["role"][k])], pts, float(a["width_mm"][k]), float(a["height_mm"][k]), a["tool_axis"][k]
            )
        else:
            move = Travel(pts[0], bool(a["retract"][k]), float(a["z_hop_mm"][k]))
        per_layer[int(a["move_layer"][k])].append(move)
    layers = tuple(
        LayerPlan(int(i), float(z), float(h), tuple(per_layer[int(i)]), int(c), axis)
        for i, z, h, c, axis in zip(
            a["layer_index"],
            a["layer_z_mm"],
            a["layer_height_mm"],
            a["layer_component"],
            a["layer_tool_axis"],
            strict=True,
        )
    )
    return Toolpaths(layers, tuple(meta["warnings"]))
