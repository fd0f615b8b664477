"""plan_paths with support: body styles, interface, roles, order, travels and volume."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import shapely

from pentaslice.geometry.types import Area, Island, Loop
from pentaslice.layers import Layer, LayerStack
from pentaslice.stages.paths import plan_paths
from pentaslice.stages.paths.spacing import line_spacing_mm
from pentaslice.toolpaths import Extrusion, LayerPlan, Role, Toolpaths, Travel, bead_area_mm2
from pentaslice_contracts import PathSettings
from pentaslice_contracts.settings import SupportSettings

W = 0.4
H = 0.2
S = line_spacing_mm(W, H)
SUPPORT_ROLES = (Role.SUPPORT, Role.SUPPORT_INTERFACE)


def rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def disc(cx: float, cy: float, r: float, n: int = 64) -> np.ndarray:
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)])


def area(*outers: np.ndarray, holes: tuple[np.ndarray, ...] = ()) -> Area:
    """Islands from counter-clockwise outers; ``holes`` (counter-clockwise too) go in the first one."""
    first, *rest = outers
    islands = [Island(Loop(first), tuple(Loop(h[::-1]) for h in holes)), *(Island(Loop(o)) for o in rest)]
    return Area(tuple(islands))


PART = area(rect(-10, -10, 10, 10))
AROUND = area(rect(-30, -30, 30, 30), holes=(rect(-10.6, -10.6, 10.6, 10.6),))
"""A support square round the part, 0.6 mm away from it."""


NONE = Area()


def stack(part: Area, support: Area = NONE, interface: Area = NONE, layers: int = 1) -> LayerStack:
    return LayerStack(tuple(Layer(i, (i + 1) * H, H, part, support, interface) for i in range(layers)))


def plan(st: LayerStack, path: dict[str, Any] | None = None, **support: Any) -> Toolpaths:
    """The pattern alone: outline tracing is off unless asked for (its own test below)."""
    kw = {"infill_density_ratio": 0.0, "top_layers": 0, "bottom_layers": 0, **(path or {})}
    return plan_paths(st, PathSettings(**kw), support=SupportSettings(**{"outline": False, **support}))


def extrusions(layer: LayerPlan, *roles: Role) -> list[Extrusion]:
    return [m for m in layer.moves if isinstance(m, Extrusion) and (not roles or m.role in roles)]


def straight(moves: list[Extrusion], longer_than: float) -> tuple[np.ndarray, np.ndarray]:
    """Direction (deg, 0..180) and the two ends ((k, 2, 2)) of every straight piece longer than given."""
    pieces = [np.stack([m.points[:-1, :2], m.points[1:, :2]], axis=1) for m in moves]
    seg = np.concatenate(pieces) if pieces else np.zeros((0, 2, 2))
    d = seg[:, 1] - seg[:, 0]
    long = np.linalg.norm(d, axis=1) > longer_than
    angle = np.round(np.degrees(np.arctan2(d[long, 1], d[long, 0])) % 180.0, 3) % 180.0
    return angle, seg[long]


def off_edge(seg: np.ndarray, a: Area, width: float = W) -> np.ndarray:
    """Which segments ((k, 2, 2)) are not zigzag connectors along the area's edge half a width in."""
    edge = region(a).buffer(-0.5 * width, join_style="mitre").boundary
    return np.asarray(shapely.distance(shapely.points(seg.mean(axis=1)), edge) > 1e-3)


def offsets(seg: np.ndarray, angle_deg: float) -> np.ndarray:
    """Sorted distinct normal coordinates of segments at ``angle_deg``."""
    t = np.radians(angle_deg)
    v = seg.mean(axis=1) @ np.array([-np.sin(t), np.cos(t)])
    return np.unique(np.round(v, 6))


def region(a: Area) -> shapely.MultiPolygon:
    return shapely.MultiPolygon([shapely.Polygon(i.outer.points, [h.points for h in i.holes]) for i in a.islands])


def assert_inside(moves: list[Extrusion], a: Area, width: float = W) -> None:
    """Every bead stays inside the area: the centrelines are half a width in."""
    inner = region(a).buffer(-0.5 * width + 1e-3)
    for m in moves:
        assert inner.covers(shapely.LineString(m.points[:, :2]))


def volume(moves: list[Extrusion]) -> float:
    return sum(m.volume_mm3 for m in moves)


def test_lines_are_parallel_at_the_spacing_zigzagged_and_inside() -> None:
    tp = plan(stack(Area(), area(rect(-20, -20, 20, 20))), style="lines", line_spacing_mm=2.5)
    body = extrusions(tp.layers[0])
    assert {m.role for m in body} == {Role.SUPPORT}
    assert len(body) == 1, "a square is one zigzag, no travel"
    angle, seg = straight(body, 3.0)
    assert set(angle.tolist()) == {0.0}
    ys = offsets(seg, 0.0)
    np.testing.assert_allclose(np.diff(ys), 2.5, atol=1e-6)
    np.testing.assert_allclose(ys / 2.5, np.round(ys / 2.5), atol=1e-6)
    assert len(ys) == 15
    # the connectors run along the boundary half a width in
    xs = np.abs(np.concatenate([m.points[:, 0] for m in body]))
    assert xs.max() == pytest.approx(20 - 0.5 * W)
    assert_inside(body, area(rect(-20, -20, 20, 20)))


def test_lines_around_a_part_stay_in_the_support_area_at_any_angle() -> None:
    support = area(disc(0, 0, 25), holes=(rect(-10.6, -10.6, 10.6, 10.6),))
    tp = plan(stack(PART, support), style="lines", pattern_angle_deg=30.0)
    body = extrusions(tp.layers[0], Role.SUPPORT)
    assert_inside(body, support)
    angle, seg = straight(body, 5.0)
    assert set(angle.tolist()) == {30.0}
    np.testing.assert_allclose(np.diff(offsets(seg, 30.0)), 2.5, atol=1e-6)
    assert len(body) <= 4, "the zigzag is broken only by the hole"


def test_body_lines_stack_on_the_lines_below() -> None:
    shapes = [area(rect(-20, -20, 20, 20)), area(rect(-20, -20, 20, 20)), area(rect(-13, -17, 21, 9))]
    st = LayerStack(tuple(Layer(i, (i + 1) * H, H, Area(), a) for i, a in enumerate(shapes)))
    tp = plan_paths(st, PathSettings(), support=SupportSettings(style="lines", pattern_angle_deg=20.0))
    found = []
    for layer, a in zip(tp.layers, shapes, strict=True):
        angle, seg = straight(extrusions(layer, Role.SUPPORT), 4.0)
        inner = off_edge(seg, a)
        angle, seg = angle[inner], seg[inner]
        assert set(angle.tolist()) == {20.0}
        found.append(offsets(seg, 20.0))
    np.testing.assert_allclose(found[0], found[1])
    # a smaller area on the next layer keeps lines where the full one had them
    assert np.isin(np.round(found[2], 3), np.round(found[0], 3)).all()


def test_interface_is_denser_than_the_body_and_turns_every_layer() -> None:
    tp = plan(stack(Area(), interface=area(rect(-15, -15, 15, 15)), layers=2), pattern_angle_deg=10.0)
    for layer, want in zip(tp.layers, (10.0, 100.0), strict=True):
        top = extrusions(layer)
        assert {m.role for m in top} == {Role.SUPPORT_INTERFACE}
        angle, seg = straight(top, 3.0)
        assert set(angle.tolist()) == {want}
        np.testing.assert_allclose(np.diff(offsets(seg, want)), 0.6, atol=1e-6)
        assert_inside(top, area(rect(-15, -15, 15, 15)))


def test_interface_takes_over_where_it_overlaps_the_body() -> None:
    tp = plan(stack(Area(), area(rect(0, 0, 30, 10)), area(rect(0, 0, 10, 10))), style="lines")
    body = extrusions(tp.layers[0], Role.SUPPORT)
    top = extrusions(tp.layers[0], Role.SUPPORT_INTERFACE)
    assert top and body
    assert min(float(m.points[:, 0].min()) for m in body) >= 10.0 + 0.5 * W - 1e-6


def test_grid_has_both_directions_at_twice_the_spacing() -> None:
    tp = plan(stack(Area(), area(rect(-20, -20, 20, 20))), style="grid", pattern_angle_deg=15.0)
    body = extrusions(tp.layers[0], Role.SUPPORT)
    angle, seg = straight(body, 6.0)
    inner = off_edge(seg, area(rect(-20, -20, 20, 20)))
    angle, seg = angle[inner], seg[inner]
    assert set(angle.tolist()) == {15.0, 105.0}
    for a in (15.0, 105.0):
        np.testing.assert_allclose(np.diff(offsets(seg[angle == a], a)), 5.0, atol=1e-6)
    assert_inside(body, area(rect(-20, -20, 20, 20)))


def pillars(pitch: float = 4.0, size: float = 2.0, n: int = 3) -> list[np.ndarray]:
    return [rect(x, y, x + size, y + size) for x in np.arange(n) * pitch for y in np.arange(n) * pitch]


def loop_in(points: np.ndarray) -> np.ndarray | None:
    """The first closed run of the path (a point visited again), or None."""
    for i in range(len(points)):
        again = np.flatnonzero(np.abs(points[i + 1 :] - points[i]).max(axis=1) < 1e-9)
        if len(again):
            out: np.ndarray = points[i : i + 2 + int(again[0])]
            return out
    return None


def test_columns_print_a_closed_loop_round_each_pillar_filled_solid() -> None:
    cells = pillars()
    tp = plan(stack(Area(), area(*cells), layers=2), style="columns")
    for layer in tp.layers:
        body = extrusions(layer, Role.SUPPORT)
        assert len(body) == len(cells), "one path per pillar: its loop, then its lines"
        for cell in cells:
            centre = cell.mean(axis=0)
            mine = [m for m in body if np.abs(m.points[0, :2] - centre).max() < 1.5]
            assert len(mine) == 1
            pts = mine[0].points[:, :2]
            loop = loop_in(pts)
            assert loop is not None
            cheb = np.abs(loop - centre).max(axis=1)
            np.testing.assert_allclose(cheb, 1.0 - 0.5 * W, atol=1e-6)
            assert np.linalg.norm(np.diff(loop, axis=0), axis=1).sum() == pytest.approx(4 * (2 - W), abs=1e-6)
            # solid: about one bead per line spacing over the pillar
            assert volume(mine) == pytest.approx(4.0 * H, rel=0.15)
        assert_inside(body, area(*cells))
    turned = [straight(extrusions(layer), 1.0)[0] for layer in tp.layers]
    assert 0.0 in turned[0] and 90.0 in turned[1]


def test_tree_regions_get_a_wall_loop_and_lines_where_wide_enough() -> None:
    # the twig lies between two lines of the lattice: too narrow for any, it gets only its loop
    trunk, twig = disc(0, 0, 4.0), disc(12, 1.25, 0.9, 32)
    tp = plan(stack(Area(), area(trunk, twig)), style="tree", line_spacing_mm=2.5)
    body = extrusions(tp.layers[0], Role.SUPPORT)
    assert_inside(body, area(trunk, twig))
    near_trunk = [m for m in body if np.linalg.norm(m.points[:, :2], axis=1).max() < 5]
    near_twig = [m for m in body if np.linalg.norm(m.points[:, :2] - [12, 1.25], axis=1).max() < 1.5]
    assert len(near_trunk) + len(near_twig) == len(body)
    for moves, c, r in ((near_trunk, (0.0, 0.0), 4.0), (near_twig, (12.0, 1.25), 0.9)):
        loops = [loop_in(m.points[:, :2]) for m in moves]
        wall = [lp for lp in loops if lp is not None]
        assert len(wall) == 1
        dist = np.linalg.norm(wall[0] - c, axis=1)
        assert dist.max() <= r - 0.5 * W + 1e-6
        assert dist.min() >= (r - 0.5 * W) * np.cos(np.pi / 32) - 1e-6
    angle, seg = straight(near_trunk, 3.0)
    assert set(angle.tolist()) == {0.0}
    np.testing.assert_allclose(offsets(seg, 0.0), [-2.5, 0.0, 2.5], atol=1e-6)
    assert len(near_twig) == 1
    assert np.array_equal(near_twig[0].points[0], near_twig[0].points[-1])


def test_support_comes_first_with_the_first_layer_width_and_the_layer_height() -> None:
    tp = plan(stack(PART, AROUND, layers=2), path={"first_layer_line_width_mm": 0.5, "wall_count": 2}, style="lines")
    for layer, width in zip(tp.layers, (0.5, 0.4), strict=True):
        roles = [m.role for m in extrusions(layer)]
        support = [r in SUPPORT_ROLES for r in roles]
        assert support[0] and not support[-1]
        assert support == sorted(support, reverse=True), "all support before the part"
        for m in extrusions(layer, Role.SUPPORT):
            assert (m.width_mm, m.height_mm) == (width, H)
            assert np.all(m.points[:, 2] == layer.z_mm)


def test_travels_across_support_outlines_retract_like_across_walls() -> None:
    st = stack(Area(), area(*pillars()))
    crossing = plan(st, path={"retract_min_travel_mm": 50.0}, style="columns")
    travels = [m for m in crossing.layers[0].moves if isinstance(m, Travel)][1:]
    assert travels and all(t.retract for t in travels)
    free = plan(st, path={"retract_min_travel_mm": 50.0, "retract_on_wall_crossing": False}, style="columns")
    assert not any(m.retract for m in free.layers[0].moves if isinstance(m, Travel))


def test_support_areas_are_ignored_without_support_settings_or_with_mode_none() -> None:
    with_areas = stack(PART, AROUND, area(rect(-25, 20, 25, 25)), layers=2)
    bare = plan_paths(stack(PART, layers=2), PathSettings())
    for tp in (
        plan_paths(with_areas, PathSettings()),
        plan_paths(with_areas, PathSettings(), support=SupportSettings(mode="none")),
    ):
        for layer, ref in zip(tp.layers, bare.layers, strict=True):
            assert not extrusions(layer, *SUPPORT_ROLES)
            assert len(layer.moves) == len(ref.moves)
    assert extrusions(plan_paths(with_areas, PathSettings(), support=SupportSettings()).layers[0], *SUPPORT_ROLES)


@pytest.mark.parametrize(("style", "spacing"), [("lines", 2.5), ("grid", 2.5), ("lines", 1.5)])
def test_body_volume_is_area_times_density_times_height(style: str, spacing: float) -> None:
    big = area(rect(-30, -30, 30, 30))
    tp = plan(stack(Area(), big), style=style, line_spacing_mm=spacing)
    # lines `spacing` apart lay one bead per spacing: density S / spacing of a solid layer
    want = big.area * (S / spacing) * H
    assert want == pytest.approx(big.area * bead_area_mm2(W, H) / spacing)
    assert volume(extrusions(tp.layers[0], Role.SUPPORT)) == pytest.approx(want, rel=0.04)


def test_interface_volume_is_area_times_its_density_times_height() -> None:
    tp = plan(stack(PART, interface=AROUND), interface_spacing_mm=0.8)
    top = extrusions(tp.layers[0], Role.SUPPORT_INTERFACE)
    assert volume(top) == pytest.approx(AROUND.area * (S / 0.8) * H, rel=0.05)


def test_spacing_below_solid_is_raised_to_solid() -> None:
    tp = plan(stack(Area(), interface=area(rect(-10, -10, 10, 10))), interface_spacing_mm=0.2)
    top = extrusions(tp.layers[0], Role.SUPPORT_INTERFACE)
    _, seg = straight(top, 3.0)
    np.testing.assert_allclose(np.diff(offsets(seg, 0.0)), S, atol=1e-6)


def test_outline_traces_the_edges_along_the_lines_that_no_line_comes_near() -> None:
    # Lines along X every 2.5 mm in a 30 x 9 strip from y = 0.3 to 9.3: the lines at 2.5 and 7.5 lie 2.0
    # and 1.6 mm from the long edges (half a width inside), so those edges are traced; the short edges
    # are crossed by every line.
    strip = area(rect(-15, 0.3, 15, 9.3))
    traced = extrusions(plan(stack(NONE, strip), style="lines", outline=True).layers[0], Role.SUPPORT)
    plain = extrusions(plan(stack(NONE, strip), style="lines", outline=False).layers[0], Role.SUPPORT)
    extra = sum(m.length_mm for m in traced) - sum(m.length_mm for m in plain)
    assert 2 * 29.6 * 0.9 <= extra <= 2 * 29.6 + 4.0, extra  # both long edges, about their length
    edge = region(strip).buffer(-0.5 * W, join_style="mitre").boundary
    samples = shapely.line_interpolate_point(edge, np.linspace(0.0, edge.length, 400))
    beads = shapely.multilinestrings([shapely.LineString(m.points[:, :2]) for m in traced])
    # every point of the strip's outline is now within reach (half the spacing) of a support bead
    assert float(shapely.distance(samples, beads).max()) <= 1.25 + 1e-6
    untraced = shapely.multilinestrings([shapely.LineString(m.points[:, :2]) for m in plain])
    assert float(shapely.distance(samples, untraced).max()) > 1.5
