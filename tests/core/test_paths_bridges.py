"""plan_paths bridges: skin over air runs straight across the span, anchor to anchor, and nothing else changes."""

from __future__ import annotations

from typing import Any

import manifold3d as mf
import numpy as np
import pytest
import shapely

from pentaslice.geometry.polygons import from_cross_section
from pentaslice.geometry.types import Area, Mesh
from pentaslice.layers import Layer, LayerStack
from pentaslice.stages.paths import plan_paths
from pentaslice.stages.paths.bridges import bridge_angle, in_air
from pentaslice.stages.paths.hatch import boundary, hatch
from pentaslice.stages.paths.sections import rings
from pentaslice.stages.slicing import slice_layers
from pentaslice.toolpaths import Extrusion, LayerPlan, Role, Travel
from pentaslice_contracts import PathSettings, SliceSettings, SupportSettings

H = 0.2
ANCHOR = PathSettings().skin_anchor_mm


def rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def section(*outers: np.ndarray, holes: tuple[np.ndarray, ...] = ()) -> mf.CrossSection:
    region = mf.CrossSection([*outers], mf.FillRule.Positive)
    return region - mf.CrossSection([*holes], mf.FillRule.Positive) if holes else region


def area(*outers: np.ndarray, holes: tuple[np.ndarray, ...] = ()) -> Area:
    return from_cross_section(section(*outers, holes=holes))


def stack(below: Area, above: Area, low: int = 5, high: int = 4, support: Area | None = None) -> LayerStack:
    """``low`` layers of ``below``, then ``high`` of ``above`` (the first of those is layer ``low``);
    ``support`` in the layers up to two under the first ``above`` layer (one layer of Z gap)."""
    layers = []
    for i in range(low + high):
        held = support if support is not None and i < low - 1 else Area()
        layers.append(Layer(i, (i + 1) * H, H, below if i < low else above, support=held))
    return LayerStack(tuple(layers))


def plan(st: LayerStack, bridges: bool = True, **support: Any) -> Any:
    sup = SupportSettings(**support) if support else None
    return plan_paths(st, PathSettings(), support=sup, bridges=bridges)


def skin_segments(layer: LayerPlan) -> np.ndarray:
    """(s, 2, 2) every straight piece of the layer's skin extrusions (start and end XY)."""
    pieces = [m.points[:, :2] for m in layer.moves if isinstance(m, Extrusion) and m.role == Role.SKIN]
    return np.concatenate([np.stack([p[:-1], p[1:]], axis=1) for p in pieces])


def directions(segs: np.ndarray) -> np.ndarray:
    d = segs[:, 1] - segs[:, 0]
    out: np.ndarray = np.round(np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 180.0, 3) % 180.0
    return out


def over(segs: np.ndarray, hole: shapely.Geometry) -> tuple[np.ndarray, np.ndarray]:
    """Per segment: its length over ``hole`` (mm) and whether both its ends lie off it."""
    lines = shapely.linestrings(segs)
    inside = shapely.length(shapely.intersection(lines, hole))
    ends_off = ~shapely.intersects(shapely.points(segs[:, 0]), hole) & ~shapely.intersects(
        shapely.points(segs[:, 1]), hole
    )
    return inside, ends_off


def same_layer(a: LayerPlan, b: LayerPlan) -> bool:
    if len(a.moves) != len(b.moves):
        return False
    for m, n in zip(a.moves, b.moves, strict=True):
        if isinstance(m, Extrusion) and isinstance(n, Extrusion):
            if m.role != n.role or not np.array_equal(m.points, n.points):
                return False
        elif isinstance(m, Travel) and isinstance(n, Travel):
            if m.retract != n.retract or not np.array_equal(m.to, n.to):
                return False
        else:
            return False
    return True


# two 10 x 10 legs 10 mm apart under a 30 x 10 bar: the gap x in (-5, 5) is a bridge
LEGS = area(rect(-15, -5, -5, 5), rect(5, -5, 15, 5))
BAR = area(rect(-15, -5, 15, 5))
GAP = shapely.box(-5, -5, 5, 5)


def test_bridge_between_two_legs_runs_straight_from_leg_to_leg() -> None:
    tp = plan(stack(LEGS, BAR))
    segs = skin_segments(tp.layers[5])
    inside, ends_off = over(segs, GAP)
    crossing = inside > 1e-6
    # every line over the gap runs across it (along x) in one piece, from one leg to the other
    assert set(directions(segs[crossing]).tolist()) == {0.0}
    assert np.all(ends_off[crossing])
    assert np.all(inside[crossing] == pytest.approx(10.0, abs=1e-6))
    xs = np.sort(segs[crossing][:, :, 0], axis=1)
    assert np.all(xs[:, 0] <= -5 - 0.75 * ANCHOR) and np.all(xs[:, 1] >= 5 + 0.75 * ANCHOR)
    # the gap is filled: the fill region is 10 - 2 * 0.76 mm high, lines one spacing (0.357 mm) apart
    assert crossing.sum() >= 22


def test_bridge_lines_are_linked_only_over_the_legs() -> None:
    segs = skin_segments(plan(stack(LEGS, BAR)).layers[5])
    across = directions(segs) != 0.0
    # connectors and the other skin lines never enter the gap
    assert np.all(np.abs(segs[across][:, :, 0]) >= 5.0 - 1e-6)


def test_only_the_first_layer_over_the_air_changes() -> None:
    st = stack(LEGS, BAR)
    with_bridges, without = plan(st), plan(st, bridges=False)
    for n in range(len(st.layers)):
        assert same_layer(with_bridges.layers[n], without.layers[n]) == (n != 5), n
    # the layer's skin away from the bridge keeps its skin angle (45 + 90 on odd layers)
    segs = skin_segments(with_bridges.layers[5])
    length = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1)
    far = (np.abs(segs[:, :, 0]) >= 5 + ANCHOR + 0.5).all(axis=1) & (length > 1.0)
    assert far.any() and set(directions(segs[far]).tolist()) == {135.0}


def test_bridge_angle_across_two_legs() -> None:
    # the region lines may use: the gap grown into the legs, inside the bar
    region = section(rect(-7, -4, 7, 4))
    air = section(rect(-5, -5, 5, 5))
    assert bridge_angle(region, air, 0.357, 0.05) == 0.0
    turned = section(rect(-4, -7, 4, 7))
    assert bridge_angle(turned, section(rect(-5, -5, 5, 5)), 0.357, 0.05) == 90.0


def test_roof_over_a_square_hole_runs_along_a_side_no_longer_than_needed() -> None:
    plate, hole = rect(-15, -15, 15, 15), rect(-5, -5, 5, 5)
    tp = plan(stack(area(plate, holes=(hole,)), area(plate)))
    segs = skin_segments(tp.layers[5])
    inside, ends_off = over(segs, shapely.Polygon(hole))
    crossing = inside > 1e-6
    angles = set(directions(segs[crossing]).tolist())
    assert angles in ({0.0}, {90.0})
    assert np.all(ends_off[crossing]) and np.all(inside[crossing] == pytest.approx(10.0, abs=1e-6))
    length = np.linalg.norm(segs[crossing, 1] - segs[crossing, 0], axis=1)
    assert length.max() <= 10.0 + 2 * ANCHOR + 0.05


def test_l_shaped_opening_is_crossed_by_short_lines() -> None:
    plate = rect(-10, -10, 30, 30)
    arms = shapely.geometry.polygon.orient(shapely.union(shapely.box(0, 0, 5, 20), shapely.box(0, 0, 20, 5)))
    hole = np.asarray(arms.exterior.coords)[:-1]
    tp = plan(stack(area(plate, holes=(hole,)), area(plate)))
    segs = skin_segments(tp.layers[5])
    inside, ends_off = over(segs, arms)
    crossing = inside > 1e-6
    assert crossing.sum() > 20 and np.all(ends_off[crossing])
    # across an arm (5 mm, diagonally at most 7.07 mm), never along it (20 mm)
    assert inside.max() <= 5.0 * np.sqrt(2.0) + 0.1


def test_overhang_held_on_one_side_is_not_a_bridge() -> None:
    st = stack(area(rect(-5, -5, 5, 5)), area(rect(-5, -5, 15, 5)))
    assert same_layer(plan(st).layers[5], plan(st, bridges=False).layers[5])


def test_skin_over_support_is_not_a_bridge() -> None:
    held = area(rect(-4.4, -5, 4.4, 5))
    st = stack(LEGS, BAR, support=held)
    with_bridges, without = plan(st, mode="everywhere"), plan(st, bridges=False, mode="everywhere")
    assert all(same_layer(a, b) for a, b in zip(with_bridges.layers, without.layers, strict=True))
    # without support printed, the same span is a bridge again
    assert not same_layer(plan(st, mode="none").layers[5], plan(st, bridges=False, mode="none").layers[5])


def mesh(shape: mf.Manifold) -> Mesh:
    m = shape.to_mesh()
    return Mesh(np.asarray(m.vert_properties)[:, :3].astype(np.float64), np.asarray(m.tri_verts).astype(np.int64))


def test_part_without_overhangs_plans_the_same_with_and_without_bridges() -> None:
    # a plate, a block with a hole down to the plate, a cone narrowing upwards: every layer rests on the
    # one below, and the skins (the plate's and the block's tops, the hole's floor) are all over material
    block = mf.Manifold.cube((12, 12, 3)).translate((-6, -6, 2)) - mf.Manifold.cube((2.5, 2.5, 3)).translate((3, 3, 2))
    shape = mf.Manifold.cube((20, 20, 2)).translate((-10, -10, 0)) + block
    shape = shape + mf.Manifold.cylinder(3.0, 4.0, 2.0, 48).translate((0, 0, 5))
    st = slice_layers(mesh(shape), SliceSettings())
    a, b = plan(st), plan(st, bridges=False)
    assert len(st.layers) == 40
    assert all(same_layer(x, y) for x, y in zip(a.layers, b.layers, strict=True))


def test_sliced_bar_on_legs_bridges_its_first_layer() -> None:
    legs = mf.Manifold.cube((10, 10, 3)).translate((-15, -5, 0)) + mf.Manifold.cube((10, 10, 3)).translate((5, -5, 0))
    st = slice_layers(mesh(legs + mf.Manifold.cube((30, 10, 1)).translate((-15, -5, 3))), SliceSettings())
    first = next(n for n, layer in enumerate(st.layers) if layer.bottom_mm >= 3.0 - 1e-6)
    segs = skin_segments(plan(st).layers[first])
    inside, ends_off = over(segs, GAP)
    crossing = inside > 1e-6
    assert crossing.sum() >= 22 and set(directions(segs[crossing]).tolist()) == {0.0} and np.all(ends_off[crossing])


def test_in_air_matches_shapely_on_the_scanlines() -> None:
    rng = np.random.default_rng(4)
    # edges off the scanlines (k * 0.3 mm): there the two tests may differ on which side a point is
    air = section(rect(0.01, 0.01, 10, 8.01), rect(12, 0.01, 15, 3.01), holes=(rect(2, 2.01, 5, 5.01),))
    shape = shapely.difference(
        shapely.union(shapely.box(0.01, 0.01, 10, 8.01), shapely.box(12, 0.01, 15, 3.01)), shapely.box(2, 2.01, 5, 5.01)
    )
    for angle in (0.0, 30.0, 90.0, 137.0):
        theta = np.radians(angle)
        normal, along = np.array([-np.sin(theta), np.cos(theta)]), np.array([np.cos(theta), np.sin(theta)])
        k = rng.integers(-60, 60, 400)
        t = rng.uniform(-25, 25, 400)
        points = k[:, None] * 0.3 * normal + t[:, None] * along
        expected = shapely.contains_xy(shape, points[:, 0], points[:, 1])
        assert np.array_equal(in_air(air, angle, 0.3, points), expected), angle


def test_in_air_sees_the_ends_of_hatch_lines() -> None:
    # lines cut by a region reaching past the air on the right: left ends over air, right ends not
    region = section(rect(0, 0, 10, 4))
    h = hatch(boundary(rings(region)), 0.0, 0.5, 0.0, 0.05)
    inside = in_air(section(rect(-1, -1, 6, 5)), 0.0, 0.5, h.xy)
    assert np.array_equal(inside, h.xy[:, 0] < 5)


def wall_starts(layer: LayerPlan, role: Role) -> list[np.ndarray]:
    return [m.points[0, :2] for m in layer.moves if isinstance(m, Extrusion) and m.role == role]


def test_a_wall_loop_over_a_span_starts_over_a_leg() -> None:
    # the bar overhangs the left leg by 5 mm: its rear-left corner, where aligned seams go, is over air
    legs = area(rect(-10, -5, -3, 5), rect(3, -5, 15, 5))
    tp = plan(stack(legs, BAR))
    first_over_air, above = tp.layers[5], tp.layers[6]
    holder = shapely.box(3, -5, 15, 5).union(shapely.box(-10, -5, -3, 5))
    for role in (Role.OUTER_WALL, Role.INNER_WALL):
        (start,) = wall_starts(first_over_air, role)
        assert holder.contains(shapely.Point(start)), (role, start)
        # a layer wholly over material keeps the aligned seam: the rear-left corner
        (corner,) = wall_starts(above, role)
        assert corner[0] < -14 and corner[1] > 4


def rippled_bar(notch_mm: float = 0.0, tab_mm: float = 0.0) -> Area:
    """BAR with its front and rear edges rippled by +-0.1 mm over the gap (a scan's surface), with a
    ``notch_mm`` deep notch in the front edge by the right leg and a 4 mm wide tab ``tab_mm`` out
    from the front edge in the middle of the gap."""
    xs = np.arange(-4.75, 4.76, 0.5)
    wave = 0.1 * (-1.0) ** np.arange(len(xs))
    front = [[x, -5.0 + w] for x, w in zip(xs.tolist(), wave.tolist(), strict=True)]
    if notch_mm:
        front[-2][1] += notch_mm
    if tab_mm:
        front = [p for p in front if abs(p[0]) > 2.0]
        middle = len(front) // 2
        front[middle:middle] = [[-2.0, -5.0], [-2.0, -5.0 - tab_mm], [2.0, -5.0 - tab_mm], [2.0, -5.0]]
    rear = [[x, 5.0 - w] for x, w in zip(xs[::-1].tolist(), wave.tolist(), strict=True)]
    ring = np.array([[-15.0, -5.0], *front, [15.0, -5.0], [15.0, 5.0], *rear, [-15.0, 5.0]])
    return area(ring)


def wall_vertices(layer: LayerPlan) -> np.ndarray:
    """(n, 2) every vertex of the layer's wall extrusions."""
    walls = (Role.OUTER_WALL, Role.INNER_WALL)
    return np.concatenate([m.points[:, :2] for m in layer.moves if isinstance(m, Extrusion) and m.role in walls])


def test_rippled_walls_cross_a_span_in_one_straight_line() -> None:
    # the scanned bar's walls over the gap would follow its ripples, each bend a new strand starting
    # over air; across the span they run straight from leg to leg
    tp = plan(stack(LEGS, rippled_bar()))
    first_over_air, above = wall_vertices(tp.layers[5]), wall_vertices(tp.layers[6])
    assert (np.abs(first_over_air[:, 0]) < 4.9).sum() == 0
    # the layer above lies on the bar below it and keeps the bar's outline
    assert (np.abs(above[:, 0]) < 4.9).sum() >= 4 * 19


def test_a_straight_wall_across_a_notch_stays_inside_the_outline() -> None:
    # a notch 0.4 mm deep by the right leg: the walls run straight from the left leg to it, round it, and
    # on to the right leg, never past the outline by more than the ripples' half width
    bar = rippled_bar(notch_mm=0.4)
    tp = plan(stack(LEGS, bar))
    outline = shapely.Polygon(bar.islands[0].outer.points)
    for role in (Role.OUTER_WALL, Role.INNER_WALL):
        moves = [m.points[:, :2] for m in tp.layers[5].moves if isinstance(m, Extrusion) and m.role == role]
        (loop,) = moves
        assert outline.buffer(0.5 * 0.4 + 1e-6).covers(shapely.LineString(loop)), role
        in_gap = loop[np.abs(loop[:, 0]) < 4.9]
        assert 1 <= len(in_gap) <= 4, (role, in_gap)


def test_a_tab_over_a_span_keeps_its_walls() -> None:
    # a 2 mm tab out over the gap is the part's shape, not a ripple: its walls go round it
    verts = wall_vertices(plan(stack(LEGS, rippled_bar(tab_mm=2.0))).layers[5])
    near = np.linalg.norm(verts[:, None, :] - np.array([[-2.0, -7.0], [2.0, -7.0]]), axis=2).min(axis=0)
    assert np.all(near < 0.5)


def test_a_shelf_keeps_its_walls() -> None:
    # a shelf 0.9 mm out from the middle of a block's front: its wall runs over air, within the
    # tolerance of the line joining its ends, but that line runs along the block, across no span
    below = area(rect(-15, -5, 15, 5))
    shelf = area(np.array([[-15, -5], [-10, -5], [-10, -5.9], [10, -5.9], [10, -5], [15, -5], [15, 5], [-15, 5]]))
    verts = wall_vertices(plan(stack(below, shelf)).layers[5])
    front = verts[verts[:, 1] < -5.0]
    assert len(front) >= 4 and np.ptp(front[:, 0]) > 19.0


def test_bridge_lines_cut_short_over_air_are_dropped() -> None:
    # the notch leaves the bridge's lines next to the front wall ending over air, held on one side:
    # only lines held at both ends are bridges
    segs = skin_segments(plan(stack(LEGS, rippled_bar(notch_mm=0.4))).layers[5])
    inside, ends_off = over(segs, GAP)
    assert np.all(ends_off[inside > 1e-6])
