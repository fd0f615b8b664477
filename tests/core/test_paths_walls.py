"""plan_paths: walls, seams, gap fill, ordering and travel on small generated layer stacks."""

from __future__ import annotations

import itertools
import pickle
from typing import Any

import numpy as np
import pytest

from pentaslice.geometry.types import Area, Island, Loop
from pentaslice.layers import Layer, LayerStack
from pentaslice.stages.paths import plan_paths
from pentaslice.stages.paths.spacing import line_spacing_mm
from pentaslice.toolpaths import Extrusion, LayerPlan, Role, Travel, bead_area_mm2
from pentaslice_contracts import PathSettings

W = 0.4
S = line_spacing_mm(W, 0.2)
WALLS_ONLY = {"infill_density_ratio": 0.0, "top_layers": 0, "bottom_layers": 0}


def rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def island(outer: np.ndarray, *holes: np.ndarray) -> Island:
    return Island(Loop(outer), tuple(Loop(h[::-1]) for h in holes))


def stack(*islands: Island, layers: int = 1, h: float = 0.2) -> LayerStack:
    area = Area(tuple(islands))
    return LayerStack(tuple(Layer(i, (i + 1) * h, h, area) for i in range(layers)))


def plan(st: LayerStack, **kw: Any) -> Any:
    return plan_paths(st, PathSettings(**kw))


def extrusions(layer: LayerPlan, *roles: Role) -> list[Extrusion]:
    return [m for m in layer.moves if isinstance(m, Extrusion) and (not roles or m.role in roles)]


def chebyshev(points: np.ndarray, cx: float = 0.0, cy: float = 0.0) -> np.ndarray:
    return np.maximum(np.abs(points[:, 0] - cx), np.abs(points[:, 1] - cy))


def test_line_spacing_fills_the_layer_with_the_writers_bead_model() -> None:
    spacing = line_spacing_mm(W, 0.2)
    assert spacing == pytest.approx(W - 0.2 * (1 - np.pi / 4))
    assert spacing * 0.2 == pytest.approx(bead_area_mm2(W, 0.2))
    assert line_spacing_mm(0.4, 0.6) == pytest.approx(np.pi * 0.4 / 4)


def test_walls_are_inset_half_a_width_then_one_line_spacing() -> None:
    tp = plan(stack(island(rect(-10, -10, 10, 10))), wall_count=3, **WALLS_ONLY)
    walls = extrusions(tp.layers[0])
    assert [w.role for w in walls] == [Role.INNER_WALL, Role.INNER_WALL, Role.OUTER_WALL]
    offsets = sorted(10.0 - float(chebyshev(w.points[:, :2]).max()) for w in walls)
    assert offsets == pytest.approx([0.5 * W, 0.5 * W + S, 0.5 * W + 2 * S], abs=1e-6)
    for w in walls:
        assert np.allclose(w.points[0], w.points[-1]), "a closed loop repeats its first point"
        assert np.allclose(w.points[:, 2], 0.2)
        assert w.width_mm == W and w.height_mm == 0.2


def test_hole_gets_its_own_walls_half_a_width_away() -> None:
    tp = plan(stack(island(rect(0, 0, 20, 20), rect(8, 8, 12, 12))), wall_count=2, **WALLS_ONLY)
    outer = extrusions(tp.layers[0], Role.OUTER_WALL)
    assert len(outer) == 2
    around_hole = min(outer, key=lambda e: float(chebyshev(e.points, 10, 10).max()))
    assert chebyshev(around_hole.points, 10, 10) == pytest.approx(2.0 + 0.5 * W, abs=1e-6)
    assert len(extrusions(tp.layers[0], Role.INNER_WALL)) == 2


def test_outer_wall_first_option_orders_walls() -> None:
    st = stack(island(rect(0, 0, 20, 20)))
    default = [e.role for e in extrusions(plan(st, wall_count=3, **WALLS_ONLY).layers[0])]
    first = [e.role for e in extrusions(plan(st, wall_count=3, outer_wall_first=True, **WALLS_ONLY).layers[0])]
    assert default[-1] == Role.OUTER_WALL and default[0] == Role.INNER_WALL
    assert first[0] == Role.OUTER_WALL and first[-1] == Role.INNER_WALL


def test_first_layer_uses_its_own_line_width() -> None:
    tp = plan(stack(island(rect(0, 0, 20, 20)), layers=2), first_layer_line_width_mm=0.5, wall_count=2)
    assert {e.width_mm for e in extrusions(tp.layers[0])} == {0.5}
    assert {e.width_mm for e in extrusions(tp.layers[1])} == {W}
    outer0 = extrusions(tp.layers[0], Role.OUTER_WALL)[0]
    assert 20.0 - outer0.points[:, 0].max() == pytest.approx(0.25, abs=1e-6)


def octagon_with_notch() -> np.ndarray:
    """A ring whose vertex count and order differ from a square, so seams are not trivial."""
    angles = np.radians(np.arange(0, 360, 45) + 22.5)
    return np.column_stack([10 * np.cos(angles), 10 * np.sin(angles)])


def wall_starts(tp: Any) -> list[np.ndarray]:
    return [extrusions(layer, Role.OUTER_WALL)[0].points[0, :2] for layer in tp.layers]


def test_rear_seam_starts_every_loop_at_the_largest_y() -> None:
    tp = plan(stack(island(octagon_with_notch()), layers=3), seam="rear", wall_count=2, **WALLS_ONLY)
    for layer in tp.layers:
        for wall in extrusions(layer):
            assert wall.points[0, 1] == pytest.approx(wall.points[:, 1].max())


def test_aligned_seam_stays_in_place_across_layers_and_prefers_concave_corner() -> None:
    # an L shape: its only concave corner (10, 10) is where an aligned seam should hide
    ell = np.array([[0, 0], [20, 0], [20, 10], [10, 10], [10, 20], [0, 20]], dtype=np.float64)
    tp = plan(stack(island(ell), layers=4), seam="aligned", wall_count=1, **WALLS_ONLY)
    starts = wall_starts(tp)
    assert all(np.allclose(s, starts[0]) for s in starts)
    assert starts[0] == pytest.approx([9.8, 9.8], abs=1e-6)


def test_nearest_seam_starts_where_the_nozzle_is() -> None:
    st = stack(island(rect(0, 0, 10, 10)), island(rect(30, 0, 40, 10)))
    tp = plan(st, seam="nearest", wall_count=2, **WALLS_ONLY)
    walls = extrusions(tp.layers[0])
    for before, wall in itertools.pairwise(walls):
        here = before.points[-1, :2]
        ring = wall.points[:-1, :2]
        nearest = ring[np.argmin(np.linalg.norm(ring - here, axis=1))]
        assert np.allclose(wall.points[0, :2], nearest)


def test_thin_bar_gets_gap_fill_along_its_centre_and_a_warning() -> None:
    bar = island(rect(0, 0, 10, 0.3))
    tp = plan(stack(bar, layers=3), wall_count=2)
    for layer in tp.layers:
        moves = extrusions(layer)
        assert moves and all(m.role == Role.GAP_FILL for m in moves)
        pts = np.vstack([m.points for m in moves])
        assert np.allclose(pts[:, 1], 0.15, atol=0.02)
        assert sum(m.length_mm for m in moves) > 9.0
        assert all(0.25 <= m.width_mm <= 0.35 for m in moves)
    assert len(tp.warnings) == 1
    assert "3 regions thinner than one line width (0.4 mm) printed as gap fill" in tp.warnings[0]
    assert tp.warnings[0].startswith("layers 0, 1, 2: ")


def test_thin_bar_without_gap_fill_is_reported_not_printed() -> None:
    tp = plan(stack(island(rect(0, 0, 10, 0.3))), gap_fill=False)
    assert not extrusions(tp.layers[0])
    assert tp.warnings == ("layer 0: 1 region thinner than one line width (0.4 mm) not printed (gap fill is off)",)


def test_many_thin_layers_give_one_summary_warning() -> None:
    tp = plan(stack(island(rect(0, 0, 5, 0.25)), island(rect(0, 5, 20, 25)), layers=60))
    assert len(tp.warnings) == 1
    assert tp.warnings[0].startswith("layers 0-59 (60 layers): 60 regions")


def test_wide_bar_between_walls_gets_gap_fill_without_warning() -> None:
    # 1.0 mm: the outer wall fits (0.6 mm of centreline region), the second wall does not
    tp = plan(stack(island(rect(0, 0, 10, 1.0))), wall_count=2)
    roles = [e.role for e in extrusions(tp.layers[0])]
    assert Role.OUTER_WALL in roles and Role.GAP_FILL in roles
    assert not tp.warnings


def test_noise_thinner_than_min_feature_is_dropped_silently() -> None:
    tp = plan(stack(island(rect(0, 0, 10, 0.03)), island(rect(0, 5, 10, 15))))
    pts = np.vstack([e.points for e in extrusions(tp.layers[0])])
    assert pts[:, 1].min() > 5.0
    assert not tp.warnings


def test_each_layer_starts_with_a_travel_to_the_first_extrusion() -> None:
    tp = plan(stack(island(rect(0, 0, 20, 20)), island(rect(30, 0, 40, 10)), layers=3))
    for layer in tp.layers:
        first, second = layer.moves[0], layer.moves[1]
        assert isinstance(first, Travel) and isinstance(second, Extrusion)
        assert np.allclose(first.to, second.points[0])
        assert first.to[2] == pytest.approx(layer.z_mm)


def travels_between(layer: LayerPlan) -> list[tuple[np.ndarray, Travel]]:
    """(start xy, travel) for every travel after the first extrusion."""
    out, here = [], None
    for move in layer.moves:
        if isinstance(move, Travel):
            if here is not None:
                out.append((here, move))
            here = move.to[:2]
        else:
            here = move.points[-1, :2]
    return out


def test_travel_between_islands_retracts_and_hops_inside_one_does_not() -> None:
    st = stack(island(rect(0, 0, 20, 20)), island(rect(40, 0, 60, 20)))
    tp = plan(st, z_hop_mm=0.4, retract_min_travel_mm=2.0)
    travels = travels_between(tp.layers[0])
    crossing = [t for start, t in travels if (start[0] < 30) != (t.to[0] < 30)]
    assert len(crossing) == 1 and crossing[0].retract and crossing[0].z_hop_mm == 0.4
    for start, t in travels:
        length = float(np.linalg.norm(t.to[:2] - start))
        if all(t is not c for c in crossing) and length < 2.0:
            assert not t.retract and t.z_hop_mm == 0.0
        if length > 2.0:
            assert t.retract


def test_short_travel_across_a_gap_retracts_only_when_asked() -> None:
    # two islands 1 mm apart: the hop between them is shorter than the limit but leaves the part
    st = stack(island(rect(0, 0, 10, 10)), island(rect(11, 0, 21, 10)))
    kw = {"wall_count": 1, **WALLS_ONLY, "seam": "nearest", "retract_min_travel_mm": 20.0}
    on = [t for s, t in travels_between(plan(st, **kw).layers[0]) if (s[0] < 10.5) != (t.to[0] < 10.5)]
    off_tp = plan(st, retract_on_wall_crossing=False, **kw)
    off = [t for s, t in travels_between(off_tp.layers[0]) if (s[0] < 10.5) != (t.to[0] < 10.5)]
    assert len(on) == 1 and on[0].retract
    assert len(off) == 1 and not off[0].retract


def test_islands_are_visited_nearest_first() -> None:
    squares = [island(rect(x, 0, x + 5, 5)) for x in (0.0, 60.0, 20.0, 40.0)]
    tp = plan(stack(*squares), **WALLS_ONLY)
    order = [round(float(e.points[:, 0].min()) / 20) for e in extrusions(tp.layers[0], Role.OUTER_WALL)]
    assert order == [0, 1, 2, 3]


def test_input_is_not_mutated_and_progress_is_reported() -> None:
    st = stack(island(rect(0, 0, 20, 20), rect(5, 5, 8, 8)), layers=5)
    before = pickle.dumps(st)
    seen: list[float] = []
    plan_paths(st, PathSettings(), progress=seen.append)
    assert pickle.dumps(st) == before
    assert seen == sorted(seen) and seen[-1] == pytest.approx(1.0) and len(seen) == 5


def test_empty_layers_give_empty_plans() -> None:
    st = LayerStack((Layer(0, 0.2, 0.2, Area()), Layer(1, 0.4, 0.2, Area((island(rect(0, 0, 5, 5)),)))))
    tp = plan(st)
    assert tp.layers[0].moves == () and tp.layers[0].z_mm == 0.2
    assert extrusions(tp.layers[1])


def test_many_islands_are_toured_without_long_jumps() -> None:
    pins = [island(rect(5 * x, 5 * y, 5 * x + 2, 5 * y + 2)) for x in range(10) for y in range(10)]
    tp = plan(stack(*pins), **WALLS_ONLY, wall_count=1)
    hops = [float(np.linalg.norm(t.to[:2] - s)) for s, t in travels_between(tp.layers[0])]
    assert len(hops) == 99
    # aligned seams sit at the same corner of every pin, 5 mm apart: greedy nearest-first hops
    # to a neighbour every time but once (the end of the snake), where it skips one pin
    assert max(hops) <= 10.0 + 1e-6
    assert sum(hops) <= 100 * 5.0 + 1e-6


def test_empty_stack_gives_empty_toolpaths() -> None:
    tp = plan(LayerStack(()))
    assert tp.layers == () and tp.warnings == ()
