"""The support-free checker (tests/supportfree.py) and the generated five-axis parts (tests/fiveaxis_parts.py).

The checker must be able to fail: G-code is written here by hand (part points mapped to machine axes with
the issue's formula, written out again below, not taken from the checker) for stacks that are clean, that
step out, that hang, that print a tilted component, and that lose their rotation words.
"""

from __future__ import annotations

import io
import json
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import trimesh
from fiveaxis_parts import (
    gamma_part,
    pcd_bytes,
    ply_bytes,
    sampled_cloud,
    spiral_rod,
    spiral_rod_volume,
    stl_bytes,
    xyz_bytes,
    y_part,
    y_part_volume,
)
from numpy.typing import NDArray
from supportfree import TableKinematics, check_support_free, read_axis_gcode

from pentaslice.geometry.types import Mesh
from pentaslice.pipeline import slice_model
from pentaslice.stages.load import ModelSource
from pentaslice_contracts import Settings, apply_overrides, load_profile

FloatArray = NDArray[np.float64]
H = 0.2  # layer height, mm
WIDTH = 0.4  # line width, mm
E_PER_MM = ((WIDTH - H) * H + math.pi * H * H / 4.0) / (math.pi * 1.75**2 / 4.0)  # rounded-rectangle line
STEP_55 = math.tan(math.radians(55.0)) * H  # the step a 55-degree wall makes per layer
A_POINT = (3.0, -2.0, 40.0)
C_POINT = (1.0, 2.0, 0.0)


# --- writing test G-code ------------------------------------------------------------------------------


def rx(deg: float) -> FloatArray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rz(deg: float) -> FloatArray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def machine(p: FloatArray, a_deg: float, c_deg: float, signs: tuple[float, float] = (1.0, 1.0)) -> FloatArray:
    """The issue's q = a + Rx(sA A) ((c - a) + Rz(sC C) (p - c)) for (n, 3) part points."""
    a, c = np.array(A_POINT), np.array(C_POINT)
    inner = (c - a)[None, :] + (p - c) @ rz(signs[1] * c_deg).T
    q: FloatArray = a + inner @ rx(signs[0] * a_deg).T
    return q


@dataclass
class Layer:
    """One layer: paths of (role, (n, 3) part points), printed at table angles a_deg, c_deg."""

    paths: list[tuple[str, FloatArray]]
    a_deg: float = 0.0
    c_deg: float = 0.0
    component: int | None = None
    extra: list[str] = field(default_factory=list)


def gcode(layers: Sequence[Layer], five_axis: bool = True, signs: tuple[float, float] = (1.0, 1.0)) -> str:
    """G-code of ``layers``: the kinematics header (or none), relative E, each path after a travel to its start;
    the table turns after a lift, between layers only."""
    lines = []
    if five_axis:
        kin = {"type": "xyzac-trt", "a_axis_point": A_POINT, "c_axis_point": C_POINT, "a_sign": signs[0],
               "c_sign": signs[1]}  # fmt: skip
        lines.append(f"; pentaslice:kinematics {json.dumps(kin)}")
    lines += ["G90", "M83", "G28", "G92 E0"]
    angles = (0.0, 0.0)
    for number, layer in enumerate(layers):
        lines += [f";LAYER:{number}", f";HEIGHT:{H}"]
        if layer.component is not None:
            lines.append(f";COMPONENT:{layer.component} A={layer.a_deg:.3f} C={layer.c_deg:.3f}")
        if (layer.a_deg, layer.c_deg) != angles:
            lines += ["G0 Z120 F600", f"G0 A{layer.a_deg:.4f} C{layer.c_deg:.4f} F3000"]
            angles = (layer.a_deg, layer.c_deg)
        for role, points in layer.paths:
            q = machine(points, *angles, signs) if five_axis else points
            lines += [f"G0 X{q[0, 0]:.4f} Y{q[0, 1]:.4f} Z{q[0, 2]:.4f} F9000", f";TYPE:{role}", "G1 F1800"]
            for k in range(1, len(q)):
                e = float(np.linalg.norm(points[k] - points[k - 1])) * E_PER_MM
                lines.append(f"G1 X{q[k, 0]:.4f} Y{q[k, 1]:.4f} Z{q[k, 2]:.4f} E{e:.5f}")
        lines += layer.extra
    return "\n".join(lines) + "\n"


def square(x0: float, y0: float, x1: float, y1: float, z: float) -> FloatArray:
    return np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z], [x0, y0, z]])


def stack(count: int, shift_layer: int | None = None, shift_mm: float = 2.0) -> list[Layer]:
    """``count`` 10 x 10 mm outer-wall loops, one a layer; layer ``shift_layer`` moved ``shift_mm`` along +X."""
    out = []
    for k in range(count):
        dx = shift_mm if k == shift_layer else 0.0
        out.append(Layer([("WALL-OUTER", square(dx, 0.0, 10.0 + dx, 10.0, H * (k + 1)))]))
    return out


def frame_points(origin: FloatArray, u: FloatArray, v: FloatArray, uv: FloatArray) -> FloatArray:
    return origin[None, :] + uv[:, :1] * u[None, :] + uv[:, 1:] * v[None, :]


def solid(u0: float, v0: float, u1: float, v1: float) -> list[tuple[str, FloatArray]]:
    """A filled rectangle in (u, v): its outline and lines along u 0.4 mm apart (as (role, (n, 2)) paths)."""
    paths = [("WALL-OUTER", square(u0, v0, u1, v1, 0.0)[:, :2])]
    v = v0 + WIDTH
    while v < v1 - WIDTH / 2:
        paths.append(("FILL", np.array([[u0 + WIDTH, v], [u1 - WIDTH, v]])))
        v += WIDTH
    return paths


TILT = (30.0, 90.0)  # A, C of the tilted component: tool axis (0.5, 0, 0.866), leaning 30 degrees to +X
CUT_Z = 6.0  # the cut plane passes through (0, 0, CUT_Z) square to the tilted tool axis


def tilted_part(child_layers: int = 15) -> tuple[list[Layer], FloatArray]:
    """A 10 x 10 mm solid base cut off by the plane square to the tilted axis, then a solid 8 x 8 mm
    component printed on the cut in layers parallel to it (at A, C = TILT). Returns the layers and the axis."""
    t = np.array([math.sin(math.radians(TILT[0])), 0.0, math.cos(math.radians(TILT[0]))])
    cut = float(t @ [0.0, 0.0, CUT_Z])
    layers = []
    for k in range(60):
        z = H * (k + 1)
        x_max = min(5.0, (cut - t[2] * z) / t[0])  # every nozzle point stays under the cut plane
        if x_max < -5.0 + 4 * WIDTH:
            break
        paths = [(role, np.column_stack([uv, np.full(len(uv), z)])) for role, uv in solid(-5.0, -5.0, x_max, 5.0)]
        layers.append(Layer(paths))
    u, v = np.array([t[2], 0.0, -t[0]]), np.array([0.0, 1.0, 0.0])
    for j in range(child_layers):
        origin = np.array([0.0, 0.0, CUT_Z]) + H * (j + 1) * t
        paths = [(role, frame_points(origin, u, v, uv)) for role, uv in solid(-4.0, -4.0, 4.0, 4.0)]
        layers.append(Layer(paths, *TILT))
    return layers, t


# --- the checker on hand-made G-code ------------------------------------------------------------------


def test_a_vertical_stack_is_clean() -> None:
    report = check_support_free(gcode(stack(20)))
    assert report.ok(), report.summary()
    assert report.outer_wall_overhang_mm == 0.0 and report.hanging_mm == 0.0 and report.support_mm == 0.0
    assert report.outer_wall_mm == pytest.approx(20 * 40.0)
    assert report.layer_height_mm == pytest.approx(H) and report.width_mm == pytest.approx(WIDTH, abs=1e-3)
    assert report.components == 1 and report.tool_axes == 1 and report.rotations_only_between_components
    assert len(report.layers) == 20 and report.layers[0].on_bed and not report.layers[1].on_bed


def test_component_labels_split_runs_of_one_tool_axis() -> None:
    layers = stack(20)
    for k, layer in enumerate(layers):
        layer.component = 0 if k < 10 else 1
    report = check_support_free(gcode(layers))
    assert report.components == 2 and report.tool_axes == 1 and report.ok()
    assert [layer.component for layer in report.layers] == [0] * 10 + [1] * 10


def test_a_layer_shifted_sideways_hangs_and_overhangs_by_the_right_lengths() -> None:
    report = check_support_free(gcode(stack(20, shift_layer=10)))
    assert not report.ok()
    # layer 10 is x in [2, 12]: beyond x = 10 + 1.5 line widths its far side and the ends of the two sides
    # along X hang; its near side (x = 2) spans the hollow inside and is anchored on both ends: a bridge
    assert report.hanging_mm == pytest.approx(10.0 + 2 * (2.0 - 1.5 * WIDTH), abs=0.2)
    assert report.bridged_mm == pytest.approx(10.0 - 2 * 1.5 * WIDTH, abs=0.2)
    # the outer wall steps out farther than a 55-degree wall would wherever it is STEP_55 off the layer below
    assert report.outer_wall_overhang_mm == pytest.approx(10.0 + 2 * (2.0 - STEP_55) + (10.0 - 2 * STEP_55), abs=0.3)
    bad = [layer.index for layer in report.layers if layer.hanging_mm or layer.outer_wall_overhang_mm]
    assert bad == [10]  # the layer above rests on the one two layers down, within the window
    point = report.layers[10].point
    assert point is not None and point[0] > 10.0 + 1.5 * WIDTH - 1e-6
    assert report.hanging_roles == {"WALL-OUTER": pytest.approx(report.hanging_mm)}
    assert "layer 10" in report.summary()


def test_a_gentle_step_is_within_55_degrees_and_a_steeper_one_is_not() -> None:
    gentle = check_support_free(gcode(stack(20, shift_layer=10, shift_mm=0.8 * STEP_55)))
    assert gentle.outer_wall_overhang_mm == 0.0 and gentle.hanging_mm == 0.0
    steep = check_support_free(gcode(stack(20, shift_layer=10, shift_mm=1.5 * STEP_55)))
    # the far side steps out; the near side steps in over the hollow inside, the wall's inner face overhangs
    # there (but for its ends, near the sides along X); the sides along X stick out by 0.5 STEP_55
    expected = 10.0 + (10.0 - 2 * STEP_55) + 2 * 0.5 * STEP_55
    assert steep.outer_wall_overhang_mm == pytest.approx(expected, abs=0.3) and steep.hanging_mm == 0.0


def test_a_tilted_component_on_its_base_is_clean() -> None:
    layers, axis = tilted_part()
    text = gcode(layers)
    moves = read_axis_gcode(text)
    tilted = moves.e > 0
    tilted &= moves.start[:, 3] == TILT[0]
    # the tilted component's layers are planar in machine coordinates: one machine Z each
    assert len(np.unique(np.round(moves.end[tilted, 2], 3))) == 15
    report = check_support_free(text)
    assert report.ok(max_overhang_ratio=0.0), report.summary()
    assert report.components == 2 and report.tool_axes == 2 and report.rotations_only_between_components
    assert report.rotation_moves == 1 and report.kinematics == "xyzac-trt"
    child = [layer for layer in report.layers if layer.a_deg == TILT[0]]
    assert len(child) == 15 and {layer.c_deg for layer in child} == {TILT[1]}
    assert np.allclose([layer.tool_axis for layer in child], axis, atol=1e-6)
    cut = float(axis @ [0.0, 0.0, CUT_Z])
    assert [layer.level_mm for layer in child] == pytest.approx([cut + H * (j + 1) for j in range(15)], abs=1e-3)
    assert all(layer.height_mm == pytest.approx(H) for layer in report.layers)


def test_the_tilted_component_without_its_rotation_words_hangs() -> None:
    layers, _ = tilted_part()
    text = "\n".join(
        line if line.startswith(";") else re.sub(r"\s[AC]-?[\d.]+", "", line) for line in gcode(layers).splitlines()
    )
    report = check_support_free(text)
    assert not report.ok() and report.components == 1 and report.rotation_moves == 0
    first_child = report.layers[-15]
    assert first_child.hanging_mm > 0.9 * first_child.path_mm > 0, report.summary()


def test_the_table_senses_are_read_from_the_header() -> None:
    layers, _ = tilted_part(child_layers=4)
    flipped = [Layer(layer.paths, -layer.a_deg, -layer.c_deg) for layer in layers]
    assert check_support_free(gcode(flipped, signs=(-1.0, -1.0))).ok(max_overhang_ratio=0.0)
    # the angles of one machine read with the other's senses put the component somewhere else
    wrong = gcode(layers, signs=(1.0, 1.0)).replace('"a_sign": 1.0', '"a_sign": -1.0')
    assert check_support_free(wrong).hanging_mm > 10.0


def test_kinematics_maps_machine_to_part_and_back() -> None:
    kin = TableKinematics("xyzac-trt", A_POINT, C_POINT, 1.0, 1.0)
    rng = np.random.default_rng(3)
    p = rng.uniform(-30, 30, (50, 3))
    a, c = rng.uniform(-90, 90, 50), rng.uniform(-400, 400, 50)
    q = np.array([machine(p[i : i + 1], a[i], c[i])[0] for i in range(50)])
    assert np.allclose(kin.to_part(q, a, c), p, atol=1e-9)
    assert np.allclose(kin.to_machine(p, a, c), q, atol=1e-9)
    # tilting the table 90 degrees about +X brings the part's +Y up to the nozzle: that is the tool axis
    plain = TableKinematics("xyzac-trt")
    assert np.allclose(plain.tool_axis(np.array([90.0]), np.array([0.0])), [[0.0, 1.0, 0.0]])
    assert np.allclose(plain.to_part(np.array([[0.0, -1.0, 0.0]]), np.array([90.0]), np.array([0.0])), [[0, 0, 1]])
    # the build direction n -> A = acos(n_z), C = atan2(n_x, n_y)
    n = np.array([0.3, -0.5, 0.81])
    n /= np.linalg.norm(n)
    a_deg, c_deg = math.degrees(math.acos(n[2])), math.degrees(math.atan2(n[0], n[1]))
    assert np.allclose(plain.tool_axis(np.array([a_deg]), np.array([c_deg]))[0], n)


def test_rotating_while_extruding_is_reported() -> None:
    layers = stack(5)
    layers[-1].extra = ["G1 X0 Y0 A5 E0.1", "G1 X3 Y1 A8 E0.1"]  # turning on the spot, and while moving
    report = check_support_free(gcode(layers))
    assert not report.rotations_only_between_components and report.rotating_extrusions == 2
    assert not report.ok()


def test_support_roles_are_counted() -> None:
    layers = stack(10)
    for k, layer in enumerate(layers):
        z = H * (k + 1)
        layer.paths.append(("SUPPORT", np.array([[20.0, 0.0, z], [20.0, 10.0, z]])))
        layer.paths.append(("SUPPORT-INTERFACE", np.array([[22.0, 0.0, z], [22.0, 5.0, z]])))
    report = check_support_free(gcode(layers, five_axis=False))
    assert report.support_mm == pytest.approx(10 * 15.0)
    assert report.support_filament_mm == pytest.approx(10 * 15.0 * E_PER_MM, rel=1e-3)
    assert report.hanging_mm == 0.0 and not report.ok() and report.kinematics == "xyz"


def test_arcs_are_followed() -> None:
    lines = ["G90", "M83"]
    for k in range(10):
        z = H * (k + 1)
        lines += [f";LAYER:{k}", f"G0 X15 Y10 Z{z:.2f}", ";TYPE:WALL-OUTER"]
        lines += [f"G2 X5 Y10 I-5 J0 E{math.pi * 5 * E_PER_MM:.5f}", f"G2 X15 Y10 I5 J0 E{math.pi * 5 * E_PER_MM:.5f}"]
    report = check_support_free("\n".join(lines))
    assert report.outer_wall_mm == pytest.approx(10 * 2 * math.pi * 5, rel=1e-3)
    assert report.ok(max_overhang_ratio=0.0), report.summary()


def test_an_empty_file_has_nothing_to_report() -> None:
    report = check_support_free("G28\nG1 X10 Y10\n")
    assert report.path_mm == 0.0 and report.layers == () and report.components == 0


# --- the generated parts ------------------------------------------------------------------------------


def as_trimesh(mesh: Mesh) -> trimesh.Trimesh:
    return trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), process=False)


@pytest.mark.parametrize(
    ("build", "volume"),
    [(gamma_part, 12.0 * 12.0 * 80.0), (y_part, y_part_volume()), (spiral_rod, spiral_rod_volume())],
    ids=["gamma", "y", "spiral"],
)
def test_parts_are_closed_outward_and_of_the_expected_volume(build: Callable[[], Mesh], volume: float) -> None:
    mesh = build()
    solid_ = as_trimesh(mesh)
    assert solid_.is_watertight and solid_.is_winding_consistent
    assert solid_.volume > 0 and solid_.volume == pytest.approx(volume, rel=0.03)
    low, high = mesh.bounds
    assert low[2] == pytest.approx(0.0) and np.allclose((low[:2] + high[:2]) / 2, 0.0, atol=1e-9)


def test_part_shapes() -> None:
    gamma = gamma_part().bounds
    assert np.allclose(gamma[1] - gamma[0], [52.0, 12.0, 40.0])
    y = y_part().bounds
    reach = 35.0 * math.sin(math.radians(55.0)) + 5.0 * math.cos(math.radians(55.0))
    assert y[1, 0] == pytest.approx(reach, abs=0.05) and y[1, 2] > 30.0 + 35.0 * math.cos(math.radians(55.0))
    rod = spiral_rod()
    # the foot stands on the bed: its flat end cap is the only face at z = 0, pointing down
    normals = as_trimesh(rod).face_normals
    on_bed = np.all(np.abs(rod.triangles[:, :, 2]) < 1e-9, axis=1)
    assert on_bed.sum() == 24 and np.allclose(normals[on_bed], [0.0, 0.0, -1.0])
    # the top: the helix end (foot 25, bend of radius 8 from vertical to the helix's slope, 1.25 x 40 of helix)
    # plus the tilted end cap's reach, rod radius x cos(slope)
    rise = 40.0 / (2 * math.pi)
    slope = math.atan2(rise, 15.0)  # of the helix above horizontal
    top = 25.0 + 8.0 * math.cos(slope) + 50.0 + 3.0 * math.cos(slope)
    assert rod.bounds[1, 2] == pytest.approx(top, abs=0.01)


def test_sampled_cloud_lies_on_the_surface_with_outward_normals() -> None:
    mesh = y_part()
    points, normals = sampled_cloud(mesh, 4000, noise_mm=0.05, seed=1)
    assert points.shape == normals.shape == (4000, 3)
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    clean, clean_normals = sampled_cloud(mesh, 4000, noise_mm=0.0, seed=1)
    assert np.array_equal(normals, clean_normals)
    noise = points - clean  # the same seed draws the same surface points, then the noise
    assert float(noise.std()) == pytest.approx(0.05, rel=0.05) and abs(float(noise.mean())) < 0.005
    # on the surface, normals outward: just inside along -n is in the solid, just outside along +n is not
    inside = winding_numbers(mesh, clean[:400] - 0.05 * normals[:400])
    outside = winding_numbers(mesh, clean[:400] + 0.05 * normals[:400])
    assert np.mean(inside > 0.5) > 0.99 and np.mean(outside < 0.5) > 0.99
    again, _ = sampled_cloud(mesh, 4000, noise_mm=0.05, seed=1)
    assert np.array_equal(points, again)


def winding_numbers(mesh: Mesh, points: FloatArray) -> FloatArray:
    """(n,) generalised winding number of each point: 1 inside a closed outward mesh, 0 outside (the solid
    angles of its triangles, Van Oosterom and Strackee)."""
    corners = mesh.triangles[None, :, :, :] - points[:, None, None, :]  # (n, m, 3, 3)
    a, b, c = corners[:, :, 0], corners[:, :, 1], corners[:, :, 2]
    la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (a, b, c))
    det = np.einsum("nmi,nmi->nm", a, np.cross(b, c))
    ab, ac, bc = (np.einsum("nmi,nmi->nm", u, v) for u, v in ((a, b), (a, c), (b, c)))
    div = la * lb * lc + ab * lc + ac * lb + bc * la
    result: FloatArray = np.arctan2(det, div).sum(axis=1) / (2.0 * math.pi)
    return result


def test_files_read_back() -> None:
    mesh = gamma_part()
    stl = trimesh.load(io.BytesIO(stl_bytes(mesh)), file_type="stl")
    assert isinstance(stl, trimesh.Trimesh)
    assert stl.is_watertight and stl.volume == pytest.approx(11520.0)
    points, normals = sampled_cloud(mesh, 500, seed=2)
    ply = trimesh.load(io.BytesIO(ply_bytes(points, normals)), file_type="ply")
    assert isinstance(ply, trimesh.PointCloud)
    assert np.allclose(np.asarray(ply.vertices), points, atol=1e-4)
    table = np.loadtxt(io.BytesIO(xyz_bytes(points, normals)))
    assert table.shape == (500, 6) and np.allclose(table[:, :3], points, atol=1e-6)
    assert np.loadtxt(io.BytesIO(xyz_bytes(points))).shape == (500, 3)
    ascii_pcd = pcd_bytes(points, normals).split(b"DATA ascii\n", 1)
    assert np.allclose(np.loadtxt(io.BytesIO(ascii_pcd[1]))[:, 3:], normals, atol=1e-6)
    binary = pcd_bytes(points, binary=True).split(b"DATA binary\n", 1)[1]
    assert np.allclose(np.frombuffer(binary, dtype="<f4").reshape(-1, 3), points, atol=1e-4)


# --- our planar slicer's output today -----------------------------------------------------------------


def planar_gcode(model: Path, **overrides: object) -> str:
    settings = apply_overrides(Settings(), {"orient.mode": "none", **overrides})
    result = slice_model([ModelSource(model.name, model.read_bytes())], settings, load_profile("generic-3axis"))
    return result.gcode.text


def test_planar_y_shape_without_and_with_support(models_dir: Path) -> None:
    y_shape = models_dir / "y_shape.stl"
    bare = planar_gcode(y_shape, **{"support.mode": "none"})
    report = check_support_free(bare)
    # its arms lean 45 degrees: within 55, so nothing steps out or hangs; at 40 degrees the arms' undersides do
    assert report.ok(), report.summary()
    assert report.outer_wall_overhang_mm == 0.0 and report.components == 1
    strict = check_support_free(bare, overhang_deg=40.0)
    assert strict.overhang_ratio > 0.05 and strict.hanging_mm == 0.0
    supported = check_support_free(
        planar_gcode(y_shape, **{"support.mode": "everywhere", "support.overhang_angle_deg": 40.0})
    )
    assert supported.support_mm > 1000.0 and not supported.ok()
    assert supported.outer_wall_mm == pytest.approx(report.outer_wall_mm, rel=0.01)
