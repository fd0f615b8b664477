"""plan_paths: skins, infill patterns and density, zigzag linking, and containment."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import manifold3d as mf
import numpy as np
import pytest
import shapely
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from pentaslice.geometry.polygons import from_cross_section, rings_to_cross_section
from pentaslice.geometry.types import Area, Island, Loop
from pentaslice.layers import Layer, LayerStack
from pentaslice.stages.paths import plan_paths
from pentaslice.stages.paths.skins import window_intersections
from pentaslice.stages.paths.spacing import line_spacing_mm
from pentaslice.toolpaths import Extrusion, LayerPlan, Role
from pentaslice_contracts import PathSettings

MODELS = Path(__file__).resolve().parents[2].parent / "shared" / "models"
W = 0.4
S = line_spacing_mm(W, 0.2)
"""Centre distance of side-by-side lines (walls, solid skin); sparse infill is S / density apart."""
SPARSE_ONLY = {"top_layers": 0, "bottom_layers": 0}
FILL_INSET = 0.5 * W + S + 0.5 * W - 0.1 * W
"""Two walls, default overlap: the fill region starts this far inside the outline."""


def square(half: float, cx: float = 0.0, cy: float = 0.0) -> Area:
    ring = np.array([[-half, -half], [half, -half], [half, half], [-half, half]]) + np.array([cx, cy])
    return Area((Island(Loop(ring)),))


def stack(areas: list[Area], h: float = 0.2) -> LayerStack:
    return LayerStack(tuple(Layer(i, (i + 1) * h, h, a) for i, a in enumerate(areas)))


def plan(st_: LayerStack, **kw: Any) -> Any:
    return plan_paths(st_, PathSettings(**kw))


def extrusions(layer: LayerPlan, *roles: Role) -> list[Extrusion]:
    return [m for m in layer.moves if isinstance(m, Extrusion) and (not roles or m.role in roles)]


def segments(moves: list[Extrusion]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Direction (deg, 0..180), length and midpoint of every straight piece of the moves."""
    pts = [m.points[:, :2] for m in moves]
    if not pts:
        return np.zeros(0), np.zeros(0), np.zeros((0, 2))
    d = np.vstack([np.diff(p, axis=0) for p in pts])
    mid = np.vstack([0.5 * (p[1:] + p[:-1]) for p in pts])
    angle = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 180.0
    return np.round(angle, 3) % 180.0, np.linalg.norm(d, axis=1), mid


def line_directions(moves: list[Extrusion], longer_than: float) -> set[float]:
    angle, length, _ = segments(moves)
    return {float(a) for a in np.unique(angle[length > longer_than])}


def test_box_gets_skin_on_bottom_and_top_layers_only() -> None:
    tp = plan(stack([square(10)] * 20), top_layers=3, bottom_layers=3)
    for layer in tp.layers:
        solid = layer.index < 3 or layer.index >= 17
        assert bool(extrusions(layer, Role.SKIN)) == solid
        assert bool(extrusions(layer, Role.INFILL)) != solid


def test_skin_lines_are_solid_and_turn_90_degrees_per_layer() -> None:
    tp = plan(stack([square(10)] * 2), skin_angle_deg=30.0, top_layers=1, bottom_layers=1)
    for layer, angle in zip(tp.layers, (30.0, 120.0), strict=True):
        skin = extrusions(layer, Role.SKIN)
        assert line_directions(skin, 3 * W) == {angle}
        a, length, _ = segments(skin)
        expected = (20 - 2 * FILL_INSET) ** 2 / S
        assert length[a == angle].sum() == pytest.approx(expected, rel=0.03)


def test_top_skin_covers_what_the_layers_above_leave_open_plus_an_anchor() -> None:
    areas = [square(10)] * 10 + [square(4)] * 10
    tp = plan(stack(areas), top_layers=3, bottom_layers=3, skin_anchor_mm=2.0)
    reach = 4.0 - 2.0
    for index in (7, 8, 9):
        layer = tp.layers[index]
        _, _, skin_mid = segments(extrusions(layer, Role.SKIN))
        _, _, fill_mid = segments(extrusions(layer, Role.INFILL))
        assert len(skin_mid) and len(fill_mid)
        assert np.abs(skin_mid).max(axis=1).min() > reach - W
        assert np.abs(fill_mid).max(axis=1).max() < reach + W
    assert not extrusions(tp.layers[6], Role.SKIN)


def sparse_length(tp: Any, directions: set[float]) -> float:
    a, length, _ = segments(extrusions(tp.layers[0], Role.INFILL))
    return float(length[np.isin(a, list(directions))].sum())


@pytest.mark.parametrize(
    ("pattern", "directions"),
    [("rectilinear", {45.0}), ("grid", {45.0, 135.0}), ("triangles", {45.0, 105.0, 165.0})],
)
@pytest.mark.parametrize("density", [0.15, 0.4])
def test_line_length_matches_density(pattern: str, directions: set[float], density: float) -> None:
    tp = plan(stack([square(20)]), infill_pattern=pattern, infill_density_ratio=density, **SPARSE_ONLY)
    region = (40 - 2 * FILL_INSET) ** 2
    assert sparse_length(tp, directions) == pytest.approx(region * density / S, rel=0.04)
    assert line_directions(extrusions(tp.layers[0], Role.INFILL), 7 * S / density) == directions


@pytest.mark.parametrize(("walls", "overlap", "inset"), [(2, 0.1, FILL_INSET), (1, 0.3, 0.7 * W), (0, 0.1, 0.5 * W)])
def test_fill_stops_short_of_the_innermost_wall_by_the_overlap(walls: int, overlap: float, inset: float) -> None:
    tp = plan(
        stack([square(10)]),
        wall_count=walls,
        infill_wall_overlap_ratio=overlap,
        infill_density_ratio=1.0,
        **SPARSE_ONLY,
    )
    pts = np.vstack([m.points[:, :2] for m in extrusions(tp.layers[0], Role.INFILL)])
    assert np.abs(pts).max() == pytest.approx(10 - inset, abs=1e-6)
    assert len(extrusions(tp.layers[0], Role.OUTER_WALL, Role.INNER_WALL)) == walls


def test_window_intersections_match_brute_force() -> None:
    sizes = [5.0, 3.0, 4.0, 2.0, 6.0, 1.5, 3.5]
    sections = [mf.CrossSection.square([s, s], center=True) for s in sizes]
    for n in (1, 2, 3, 4, 7):
        got = [w.area() for w in window_intersections(sections, n)]
        want = [min(sizes[i : i + n]) ** 2 for i in range(len(sizes) - n + 1)]
        assert got == pytest.approx(want, rel=1e-9)
    assert window_intersections(sections, 8) == []


def test_rectilinear_turns_every_layer_and_grid_does_not() -> None:
    st_ = stack([square(20)] * 2)
    rect = plan(st_, infill_pattern="rectilinear", infill_angle_deg=10.0, **SPARSE_ONLY)
    grid = plan(st_, infill_pattern="grid", infill_angle_deg=10.0, **SPARSE_ONLY)
    assert [line_directions(extrusions(lay, Role.INFILL), 5.0) for lay in rect.layers] == [{10.0}, {100.0}]
    assert [line_directions(extrusions(lay, Role.INFILL), 9.0) for lay in grid.layers] == [{10.0, 100.0}] * 2


def test_staggered_shifts_same_direction_layers_by_half_a_spacing() -> None:
    tp = plan(stack([square(20)] * 4), infill_pattern="staggered", infill_angle_deg=0.0, **SPARSE_ONLY)
    spacing = S / 0.2
    for index, phase in ((0, 0.0), (2, 0.5 * spacing)):
        a, length, mid = segments(extrusions(tp.layers[index], Role.INFILL))
        ys = mid[(a == 0.0) & (length > 3 * spacing), 1]
        assert len(ys) > 10
        off_grid = np.abs((ys - phase + 0.5 * spacing) % spacing - 0.5 * spacing)
        assert off_grid.max() < 1e-6
    assert line_directions(extrusions(tp.layers[1], Role.INFILL), 3 * spacing) == {90.0}


def test_concentric_loops_are_closed_and_one_spacing_apart() -> None:
    tp = plan(stack([square(10)]), infill_pattern="concentric", infill_density_ratio=0.25, **SPARSE_ONLY)
    loops = extrusions(tp.layers[0], Role.INFILL)
    assert len(loops) > 3
    assert all(np.allclose(loop.points[0], loop.points[-1]) for loop in loops)
    halves = sorted(float(np.abs(loop.points[:, :2]).max()) for loop in loops)
    assert np.diff(halves) == pytest.approx(S / 0.25, abs=1e-6)
    assert halves[-1] == pytest.approx(10 - FILL_INSET - 0.5 * W, abs=1e-6)


def test_density_zero_and_one() -> None:
    none = plan(stack([square(10)]), infill_density_ratio=0.0, **SPARSE_ONLY)
    solid = plan(stack([square(10)]), infill_density_ratio=1.0, **SPARSE_ONLY)
    assert not extrusions(none.layers[0], Role.INFILL)
    a, length, _ = segments(extrusions(solid.layers[0], Role.INFILL))
    assert length[a == 45.0].sum() == pytest.approx((20 - 2 * FILL_INSET) ** 2 / S, rel=0.03)


def test_lines_in_a_convex_region_link_into_one_zigzag() -> None:
    for pattern in ("rectilinear", "staggered"):
        tp = plan(stack([square(15)]), infill_pattern=pattern, **SPARSE_ONLY)
        assert len(extrusions(tp.layers[0], Role.INFILL)) == 1
    skin = plan(stack([square(15)]), top_layers=1, bottom_layers=1)
    assert len(extrusions(skin.layers[0], Role.SKIN)) == 1


def test_lines_around_a_hole_link_without_crossing_it() -> None:
    outer = np.array([[-15, -15], [15, -15], [15, 15], [-15, 15]], dtype=np.float64)
    hole = np.array([[-5, -5], [-5, 5], [5, 5], [5, -5]], dtype=np.float64)
    area = Area((Island(Loop(outer), (Loop(hole),)),))
    tp = plan(stack([area]), **SPARSE_ONLY)
    infill = extrusions(tp.layers[0], Role.INFILL)
    assert 1 < len(infill) <= 4
    hole_poly = shapely.Polygon(hole).buffer(0.5 * W - 1e-6, join_style="mitre")
    for move in infill:
        assert not shapely.intersects(shapely.LineString(move.points[:, :2]), hole_poly)


def _outline(area: Area) -> shapely.MultiPolygon:
    return shapely.MultiPolygon([shapely.Polygon(i.outer.points, [h.points for h in i.holes]) for i in area.islands])


def assert_inside(tp: Any, areas: list[Area]) -> None:
    """Gap fill stays inside the outline; everything else a half line width inside it, but for walls
    drawn straight across a span (spans.py), whose centre line may come half a width past the outline
    over air."""
    below = shapely.MultiPolygon()
    for layer, area in zip(tp.layers, areas, strict=True):
        outline = _outline(area)
        # contours are simplified by tol.simplify_mm (5 um) before offsetting
        inner = outline.buffer(-0.5 * W + 6e-3, quad_segs=32)
        reach = outline.buffer(0.5 * W + 1e-6, quad_segs=32)
        over_air = reach.intersection(outline.difference(below).buffer(W)) if layer.index else None
        for move in extrusions(layer):
            line = shapely.LineString(move.points[:, :2])
            region = outline.buffer(1e-6) if move.role == Role.GAP_FILL else inner
            if over_air is not None and move.role in (Role.OUTER_WALL, Role.INNER_WALL):
                region = region.union(over_air)
            assert region.covers(line), f"layer {layer.index}: {move.role} leaves the outline"
        below = outline


def random_area(rects: list[tuple[float, float, float, float]], hole: tuple[float, float, float]) -> Area:
    shapes = [mf.CrossSection.square([w, h]).translate([x, y]) for x, y, w, h in rects]
    section = mf.CrossSection.batch_boolean(shapes, mf.OpType.Add)
    hx, hy, r = hole
    section = section - mf.CrossSection.circle(r, 24).translate([hx, hy])
    return from_cross_section(section, 1e-3)


rect_st = st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(0.2, 12), st.floats(0.2, 12))


@settings(max_examples=20, deadline=None)
@given(
    layers=st.lists(st.lists(rect_st, min_size=1, max_size=4), min_size=1, max_size=3),
    hole=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(0.5, 4)),
    pattern=st.sampled_from(["rectilinear", "grid", "triangles", "concentric", "staggered"]),
    seam=st.sampled_from(["aligned", "nearest", "rear"]),
)
def test_no_extrusion_leaves_the_outline(
    layers: list[list[tuple[float, float, float, float]]], hole: tuple[float, float, float], pattern: str, seam: str
) -> None:
    areas = [random_area(rects, hole) for rects in layers]
    tp = plan(stack(areas), infill_pattern=pattern, seam=seam, top_layers=1, bottom_layers=1)
    assert len(tp.layers) == len(areas)
    assert_inside(tp, areas)


def trimesh_stack(path: Path, h: float = 0.2) -> LayerStack:
    """A stand-in for slice_layers: trimesh sections at mid-layer, resolved by Clipper."""
    mesh = trimesh.load(path, force="mesh")
    mesh.apply_translation(-mesh.bounds[0])
    n = int(np.ceil(mesh.bounds[1][2] / h))
    sections = mesh.section_multiplane([0, 0, 0], [0, 0, 1], (np.arange(n) + 0.5) * h)
    layers = []
    for i, sec in enumerate(sections):
        rings = [np.asarray(d)[:-1, :2] for d in sec.discrete] if sec is not None else []
        area = from_cross_section(rings_to_cross_section(rings, "evenodd"), 1e-4)
        layers.append(Layer(i, (i + 1) * h, h, area))
    return LayerStack(tuple(layers))


@pytest.mark.skipif(not (MODELS / "featuretype.stl").exists(), reason="shared models not available")
def test_real_model_every_layer_planned_inside_its_outline() -> None:
    st_ = trimesh_stack(MODELS / "featuretype.stl", h=0.4)
    tp = plan(st_)
    assert len(tp.layers) == len(st_.layers)
    for layer, source in zip(tp.layers, st_.layers, strict=True):
        assert bool(extrusions(layer, Role.OUTER_WALL)) == (not source.area.is_empty)
    assert_inside(tp, [layer.area for layer in st_.layers])


def _rect(hx: float, hy: float) -> Area:
    return Area((Island(Loop(np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]))),))


def test_skin_and_infill_are_one_nearest_first_tour() -> None:
    """Under a narrower bar, top skin lies in two bands with infill between them. The nozzle goes from
    the first band through the infill to the second, not across the infill twice (band, band, infill)."""
    tp = plan(stack([_rect(10, 10)] * 10 + [_rect(4, 10)] * 10), top_layers=3, bottom_layers=3, skin_anchor_mm=0.4)
    for layer in tp.layers[7:10]:
        roles, travel, here = [], 0.0, None
        for move in extrusions(layer):
            if here is not None:
                travel += float(np.linalg.norm(move.points[0, :2] - here))
            here = move.points[-1, :2]
            if not roles or roles[-1] != move.role:
                roles.append(move.role)
        assert roles == [Role.INNER_WALL, Role.OUTER_WALL, Role.SKIN, Role.INFILL, Role.SKIN]
        assert travel < 20.0  # 25 mm when each band and the infill are visited group by group


def _distance_to_layer(points: np.ndarray, layer: LayerPlan) -> np.ndarray:
    """(n,) distance from each point to the nearest extrusion centreline of ``layer``."""
    lines = shapely.union_all([shapely.linestrings(m.points[:, :2]) for m in extrusions(layer)])
    return np.asarray(shapely.distance(shapely.points(points), lines))


@pytest.mark.parametrize("held_up", [0, 1])
def test_skin_edges_over_sparse_infill_land_on_a_traced_line(held_up: int) -> None:
    """A stepped roof, 1 mm in per layer: each layer's top skin reaches 1 mm past the skin under it,
    over sparse infill. With ``skin_edge_support_layers`` the layer below traces that edge, and every skin
    line's end lands on a line of it; without, ends lie over the infill's open cells, beyond the 1.5 widths
    the support-free check allows."""
    areas = [square(12)] * 8 + [square(12 - 1.0 * k) for k in range(1, 9)]
    tp = plan(stack(areas), top_layers=3, bottom_layers=3, skin_anchor_mm=0.4, skin_edge_support_layers=held_up)
    worst = 0.0
    for below, layer in zip(tp.layers[8:13], tp.layers[9:14], strict=True):
        ends = np.array([p for m in extrusions(layer, Role.SKIN) for p in (m.points[0, :2], m.points[-1, :2])])
        turns = np.array([p for m in extrusions(layer, Role.SKIN) for p in m.points[1:-1, :2]])
        worst = max(worst, float(_distance_to_layer(np.vstack([ends, turns]), below).max()))
    if held_up:
        assert worst <= 0.6 * W
    else:
        assert worst > 1.5 * W  # the support-free check's hanging reach


def test_no_skin_edge_is_traced_without_infill_to_rest_on() -> None:
    areas = [square(12)] * 8 + [square(12 - 1.0 * k) for k in range(1, 9)]
    kw: dict[str, Any] = {"top_layers": 3, "bottom_layers": 3, "infill_density_ratio": 0.0}
    held = plan(stack(areas), skin_edge_support_layers=1, **kw)
    assert not any(extrusions(layer, Role.INFILL) for layer in held.layers)


def test_sloped_walls_alone_get_no_traced_skin_edge() -> None:
    """A tapering block (0.1 mm in per layer, its top far above): the only uncovered band of a layer is
    under its walls, so no skin edge runs over the infill and nothing is traced."""
    areas = [square(12 - 0.1 * k) for k in range(30)]
    kw: dict[str, Any] = {"top_layers": 3, "bottom_layers": 3, "skin_anchor_mm": 2.0}
    plain, held = plan(stack(areas), **kw), plan(stack(areas), skin_edge_support_layers=1, **kw)
    for a, b in zip(plain.layers[5:24], held.layers[5:24], strict=True):
        assert extrusions(a, Role.INFILL) and len(extrusions(b, Role.INFILL)) == len(extrusions(a, Role.INFILL))
