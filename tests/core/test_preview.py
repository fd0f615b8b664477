"""preview.json and model.stl, the browser preview's data: built by the gcode, orient and segment stages.

Stages run from artifacts, as in the worker, so these are the exact bytes a job stores.
"""

from __future__ import annotations

import io
import itertools
import json
import re
import struct
from typing import Any

import numpy as np
import pytest
import trimesh
from fiveaxis_parts import stl_bytes, y_part

from pentaslice import artifacts, artifacts_fiveaxis
from pentaslice.exports import preview
from pentaslice.gcode_reader import in_part_coordinates, read_gcode
from pentaslice.geometry.types import Mesh
from pentaslice.pipeline import Job, report_from_artifacts, run_stage, stages_for
from pentaslice.stages.gcode.templates import render_template, template_values
from pentaslice.toolpaths import Extrusion, Toolpaths
from pentaslice_contracts import Settings, apply_overrides, load_profile

Store = dict[str, bytes]


def _run(mode: str, job: Job, source: bytes, name: str) -> Store:
    store: Store = {"sources": source}
    for stage in stages_for(mode):
        store.update(run_stage(stage, job, {k: store[k] for k in stage.inputs}, name))
    return store


@pytest.fixture(scope="module")
def planar() -> tuple[Job, Store]:
    job = Job(Settings(), load_profile("generic-3axis"))
    box = trimesh.creation.box((10.0, 10.0, 10.0))
    return job, _run("planar", job, bytes(box.export(file_type="stl")), "box.stl")


@pytest.fixture(scope="module")
def five_axis() -> tuple[Job, Store]:
    job = Job(apply_overrides(Settings(), {"fiveaxis.baseline": False}), load_profile("five-axis-ac"))
    return job, _run("five-axis", job, stl_bytes(y_part()), "y.stl")


def _spans(gcode: bytes, index: dict[str, Any]) -> list[bytes]:
    return [gcode[layer["start"] : layer["end"]] for layer in index["layers"]]


def _check_spans(gcode: bytes, index: dict[str, Any], job: Job) -> None:
    """Every layer's span is its text, from its own mark to the next, and the end program follows the last."""
    layers = index["layers"]
    assert index["gcode_bytes"] == len(gcode)
    assert [layer["index"] for layer in layers] == list(range(len(layers)))
    assert all(a["end"] == b["start"] for a, b in itertools.pairwise(layers))
    for layer, span in zip(layers, _spans(gcode, index), strict=True):
        head = f";LAYER:{layer['index']}\n;Z:".encode()
        assert span.startswith(head) and span.count(b";LAYER:") == 1, span[:40]
        assert float(span.split(b"\n")[1][3:]) == layer["z_mm"]
        assert float(span.split(b"\n")[2][8:]) == layer["height_mm"]
    values = template_values(job.settings.gcode, job.profile, len(layers))
    end = "".join(line + "\n" for line in render_template(job.profile.end_gcode, values, "end")).encode()
    tail = gcode[layers[-1]["end"] :]
    assert tail.startswith(end) and tail[len(end) :].startswith(b"; estimated printing time")
    # the filament of each layer, read from its span alone, is what the whole file gives that layer
    whole = read_gcode(gcode.decode()).layer_extrusion_mm()
    alone = [read_gcode("M83\n" + span.decode()).extruded_mm for span in _spans(gcode, index)]
    np.testing.assert_allclose(alone, whole, atol=1e-9)
    assert whole.sum() > 0.0
    assert read_gcode("M83\n" + tail.decode()).extruded_mm == 0.0
    assert read_gcode(gcode[: layers[0]["start"]].decode()).extruded_mm == 0.0


def _gcode_bounds(gcode: bytes) -> np.ndarray:
    moves = in_part_coordinates(read_gcode(gcode.decode()))
    ends = np.concatenate([moves.start[moves.extruding], moves.end[moves.extruding]])
    return np.array([ends.min(axis=0), ends.max(axis=0)])


def _stl(data: bytes) -> tuple[trimesh.Trimesh, np.ndarray]:
    assert not data.startswith(b"solid") and struct.unpack("<I", data[80:84])[0] * 50 + 84 == len(data)
    loaded = trimesh.load(io.BytesIO(data), file_type="stl", process=False)
    return loaded, np.asarray(loaded.face_attributes["stl"])


def test_planar_layer_spans_delimit_each_layer(planar: tuple[Job, Store]) -> None:
    job, store = planar
    index = json.loads(store["preview"])
    assert (index["version"], index["mode"], index["kinematics"]) == (1, "planar", {"kind": "xyz"})
    assert index["components"] == []
    assert len(index["layers"]) == 50
    _check_spans(store["gcode"], index, job)
    assert [layer["z_mm"] for layer in index["layers"]] == pytest.approx([0.2 * (i + 1) for i in range(50)])
    assert {(layer["component"], layer["a_deg"], layer["c_deg"]) for layer in index["layers"]} == {(None, None, None)}


def test_planar_roles_and_bounds(planar: tuple[Job, Store]) -> None:
    _, store = planar
    index = json.loads(store["preview"])
    gcode = store["gcode"]
    first_seen = list(dict.fromkeys(m.group(1).decode() for m in re.finditer(rb"^;TYPE:(\S+)$", gcode, re.M)))
    assert index["roles"] == first_seen == list(read_gcode(gcode.decode()).roles)
    toolpaths: Toolpaths = artifacts.decode_toolpaths(store["toolpaths"])
    used = {m.role.value for plan in toolpaths.layers for m in plan.moves if isinstance(m, Extrusion)}
    assert set(index["roles"]) == used and {"WALL-OUTER", "SKIN", "FILL"} <= used
    bounds = np.array(index["bounds_mm"])
    np.testing.assert_allclose(bounds, _gcode_bounds(gcode), atol=1e-3)
    np.testing.assert_allclose(bounds[1] - bounds[0], [9.6, 9.6, 9.8], atol=0.01)  # wall centres, layer tops


def test_planar_model_stl_is_the_placed_mesh(planar: tuple[Job, Store]) -> None:
    _, store = planar
    mesh = artifacts.decode_model(store["model"]).mesh
    loaded, attribute = _stl(store["preview_mesh"])
    assert len(loaded.faces) == len(mesh.faces) and not attribute.any()
    np.testing.assert_allclose(loaded.vertices.reshape(-1, 3, 3), mesh.triangles, atol=1e-4)
    assert trimesh.Trimesh(mesh.vertices, mesh.faces).volume == pytest.approx(1000.0)
    np.testing.assert_allclose(loaded.face_normals, trimesh.Trimesh(mesh.vertices, mesh.faces).face_normals, atol=1e-6)


def test_five_axis_layers_components_and_angles_match_the_report(five_axis: tuple[Job, Store]) -> None:
    job, store = five_axis
    gcode = store["gcode"]
    index = json.loads(store["preview"])
    report = report_from_artifacts("five-axis", store, {})
    assert index["mode"] == "five-axis" and len(index["layers"]) == report["layers"]
    _check_spans(gcode, index, job)
    table = job.profile.table
    assert table is not None
    assert index["kinematics"] == {
        "kind": "xyzac-trt",
        "a_axis_point_mm": list(table.a_axis_point_mm),
        "c_axis_point_mm": list(table.c_axis_point_mm),
        "a_sign": table.a_sign,
        "c_sign": table.c_sign,
    }
    assert len(index["components"]) == len(report["components"]) == 3
    for ours, theirs in zip(index["components"], report["components"], strict=True):
        assert {k: ours[k] for k in ("index", "parent", "build_direction", "a_deg", "c_deg")} == {
            k: theirs[k] for k in ("index", "parent", "build_direction", "a_deg", "c_deg")
        }
        assert ours["last_layer"] - ours["first_layer"] + 1 == theirs["layers"]
    assert {c["parent"] for c in index["components"]} == {None, 0}
    by_index = {c["index"]: c for c in report["components"]}
    for layer in index["layers"]:
        component = by_index[layer["component"]]
        assert (layer["a_deg"], layer["c_deg"]) == (component["a_deg"], component["c_deg"])
    spans = _spans(gcode, index)
    for component in index["components"]:
        first = index["layers"][component["first_layer"]]
        turn = re.search(rb";COMPONENT:(\d+) A=(\S+) C=(\S+)\n", spans[component["first_layer"]])
        assert turn is not None and int(turn.group(1)) == component["index"]
        assert (float(turn.group(2)), float(turn.group(3))) == pytest.approx((first["a_deg"], first["c_deg"]), abs=5e-4)
    assert sum(b";COMPONENT:" in span for span in spans) == 3
    assert set(index["roles"]) == set(read_gcode(gcode.decode()).roles)
    np.testing.assert_allclose(index["bounds_mm"], _gcode_bounds(gcode), atol=0.01)


def test_five_axis_model_stl_tags_each_component(five_axis: tuple[Job, Store]) -> None:
    _, store = five_axis
    seg = artifacts_fiveaxis.decode_segmentation(store["components"])
    loaded, attribute = _stl(store["preview_mesh"])
    components = seg.tree.components
    assert len(loaded.faces) == sum(len(c.mesh.faces) for c in components)
    counts = np.bincount(attribute, minlength=len(components) + 1)
    assert counts.tolist() == [0, *(len(c.mesh.faces) for c in components)]
    for c in components:
        piece = trimesh.Trimesh(loaded.vertices, loaded.faces[attribute == c.index + 1])
        assert piece.volume == pytest.approx(c.volume_mm3, rel=1e-4)
        np.testing.assert_allclose(piece.bounds, c.mesh.bounds, atol=1e-4)  # part coordinates


def test_stl_records_are_exact() -> None:
    mesh = Mesh(np.array([[0.0, 0, 0], [2, 0, 0], [0, 3, 0], [1, 1, 1]]), np.array([[0, 1, 2], [0, 1, 1]]))
    data = preview.encode_stl(preview.PreviewMesh(mesh, np.array([7, 65535])))
    assert len(data) == 84 + 2 * 50 and data[:80] == preview.STL_HEADER
    normal, corners, attribute = struct.unpack("<3f", data[84:96]), struct.unpack("<9f", data[96:132]), data[132:134]
    assert normal == (0.0, 0.0, 1.0) and corners == (0, 0, 0, 2, 0, 0, 0, 3, 0)
    assert struct.unpack("<H", attribute)[0] == 7
    assert struct.unpack("<3f", data[134:146]) == (0.0, 0.0, 0.0), "a degenerate face gets the zero normal"
    assert struct.unpack("<H", data[182:184])[0] == 65535
    with pytest.raises(ValueError, match="one attribute per face"):
        preview.PreviewMesh(mesh, np.zeros(3))


def test_gcode_that_disagrees_with_its_toolpaths_is_refused(planar: tuple[Job, Store]) -> None:
    job, store = planar
    toolpaths = artifacts.decode_toolpaths(store["toolpaths"])
    values = template_values(job.settings.gcode, job.profile, len(toolpaths.layers))
    end_lines = render_template(job.profile.end_gcode, values, "end")
    gcode = store["gcode"]
    assert preview.gcode_preview(gcode, toolpaths, "planar", end_lines) == json.loads(store["preview"])
    with pytest.raises(ValueError, match="layer marks"):
        preview.gcode_preview(gcode.replace(b";LAYER:7\n", b";LAYER:8\n"), toolpaths, "planar", end_lines)
    with pytest.raises(ValueError, match="end template"):
        preview.gcode_preview(gcode[:-200], toolpaths, "planar", end_lines)
    with pytest.raises(ValueError, match="end template"):
        preview.gcode_preview(gcode, toolpaths, "planar", [*end_lines, "M300"])
