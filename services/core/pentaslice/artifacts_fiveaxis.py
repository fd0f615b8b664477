"""Five-axis stage outputs as bytes: the segmentation (component meshes and planes) and the sliced components.

Same container as ``artifacts``: an uncompressed ``.npz`` with one JSON ``meta`` entry, no pickle.
A component's layer stack and cover are stored with the layer codec, as byte arrays inside.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from pentaslice.artifacts import _pack, _unpack, decode_layers, encode_layers
from pentaslice.fiveaxis.components import Component, ComponentTree
from pentaslice.fiveaxis.segmentation import Segmentation
from pentaslice.fiveaxis.types import CutPlane
from pentaslice.geometry.types import Area, Mesh
from pentaslice.layers import ComponentSlices, Layer, LayerCover, LayerStack


def _plane_meta(plane: CutPlane | None) -> dict[str, Any] | None:
    if plane is None:
        return None
    return {
        "point": plane.point.tolist(),
        "normal": plane.normal.tolist(),
        "kind": plane.kind,
        "fitted_points": plane.fitted_points,
        "rms_mm": plane.rms_mm,
    }


def _plane(meta: dict[str, Any] | None) -> CutPlane | None:
    if meta is None:
        return None
    return CutPlane(
        np.array(meta["point"]), np.array(meta["normal"]), meta["kind"], meta["fitted_points"], meta["rms_mm"]
    )


def encode_segmentation(seg: Segmentation) -> bytes:
    comps = seg.tree.components
    meta = {
        "kind": "segmentation",
        "components": [
            {
                "index": c.index,
                "parent": c.parent,
                "plane": _plane_meta(c.plane),
                "direction": c.build_direction.tolist(),
                "volume_mm3": c.volume_mm3,
            }
            for c in comps
        ],
        "planes": [_plane_meta(p) for p in seg.planes],
        "tree_warnings": list(seg.tree.warnings),
        "surface_points": seg.surface_points,
        "supervoxels": seg.supervoxels,
        "concave_edge_points": seg.concave_edge_points,
        "residual_overhang_mm2": list(seg.residual_overhang_mm2),
        "warnings": list(seg.warnings),
        "table_offset_mm": list(seg.table_offset_mm),
    }
    return _pack(
        meta,
        vertex_counts=np.array([len(c.mesh.vertices) for c in comps], dtype=np.int64),
        face_counts=np.array([len(c.mesh.faces) for c in comps], dtype=np.int64),
        vertices=np.vstack([c.mesh.vertices for c in comps]) if comps else np.zeros((0, 3)),
        faces=np.vstack([c.mesh.faces for c in comps]) if comps else np.zeros((0, 3), dtype=np.int64),
    )


def decode_segmentation(data: bytes) -> Segmentation:
    meta, a = _unpack(data, "segmentation")
    vertices = np.split(a["vertices"], np.cumsum(a["vertex_counts"])[:-1])
    faces = np.split(a["faces"], np.cumsum(a["face_counts"])[:-1])
    comps = tuple(
        Component(
            c["index"], c["parent"], _plane(c["plane"]), np.array(c["direction"]), Mesh(v, f), float(c["volume_mm3"])
        )
        for c, v, f in zip(meta["components"], vertices, faces, strict=True)
    )
    planes = tuple(p for p in (_plane(m) for m in meta["planes"]) if p is not None)
    tree = ComponentTree(comps, tuple(meta["tree_warnings"]))
    return Segmentation(
        tree,
        planes,
        meta["surface_points"],
        meta["supervoxels"],
        meta["concave_edge_points"],
        tuple(meta["residual_overhang_mm2"]),
        tuple(meta["warnings"]),
        tuple(meta["table_offset_mm"]),
    )


def _bytes_array(data: bytes) -> NDArray[np.uint8]:
    return np.frombuffer(data, dtype=np.uint8)


def _cover_stack(areas: tuple[Area, ...]) -> LayerStack:
    return LayerStack(tuple(Layer(i, 0.0, 0.0, area) for i, area in enumerate(areas)))


def encode_slices(pieces: tuple[ComponentSlices, ...]) -> bytes:
    meta = {
        "kind": "component-slices",
        "pieces": [
            {
                "component": p.component,
                "direction": p.direction.tolist(),
                "rotation": p.rotation.tolist(),
                "base_mm": p.base_mm,
                "on_bed": p.on_bed,
                "cover_counts": [len(p.cover.below), len(p.cover.layers), len(p.cover.above)],
            }
            for p in pieces
        ],
    }
    arrays: dict[str, NDArray[Any]] = {}
    for k, p in enumerate(pieces):
        arrays[f"stack_{k}"] = _bytes_array(encode_layers(p.stack))
        cover = (*p.cover.below, *p.cover.layers, *p.cover.above)
        arrays[f"cover_{k}"] = _bytes_array(encode_layers(_cover_stack(cover)))
    return _pack(meta, **arrays)


def decode_slices(data: bytes) -> tuple[ComponentSlices, ...]:
    meta, a = _unpack(data, "component-slices")
    out = []
    for k, m in enumerate(meta["pieces"]):
        stack = decode_layers(a[f"stack_{k}"].tobytes())
        cover = tuple(layer.area for layer in decode_layers(a[f"cover_{k}"].tobytes()).layers)
        below, within, _ = m["cover_counts"]
        layer_cover = LayerCover(cover[:below], cover[below : below + within], cover[below + within :])
        out.append(
            ComponentSlices(
                m["component"],
                np.array(m["direction"]),
                np.array(m["rotation"]),
                m["base_mm"],
                stack,
                layer_cover,
                m["on_bed"],
            )
        )
    return tuple(out)
