"""check_collisions: the nozzle body against material printed before and against the table."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pentaslice.fiveaxis.collision import Collision, body_radius_mm, check_collisions
from pentaslice.toolpaths import Extrusion, LayerPlan, Role, Toolpaths, Travel
from pentaslice_contracts.profiles import NozzleBody, load_profile

PROFILE = load_profile("five-axis-ac")  # cone 40 degrees x 8 mm, carriage 25 mm radius up to 40 mm
UP = np.array([0.0, 0.0, 1.0])


def _frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, n)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def _square(index: int, component: int, centre: np.ndarray, n: np.ndarray, size: float) -> LayerPlan:
    """One square wall of side ``size`` around ``centre`` on the plane through it normal to ``n``."""
    u, v = _frame(n)
    ring = np.array([centre + size / 2 * (a * u + b * v) for a, b in [(-1, -1), (1, -1), (1, 1), (-1, 1), (-1, -1)]])
    return LayerPlan(index, float(n @ centre), 0.2, (Extrusion(Role.OUTER_WALL, ring, 0.4, 0.2, n),), component, n)


def _tower(first_index: int, component: int, xy: tuple[float, float], layers: int, size: float) -> list[LayerPlan]:
    return [_square(first_index + i, component, np.array([*xy, 0.2 * (i + 1)]), UP, size) for i in range(layers)]


def test_a_vertical_stack_does_not_collide() -> None:
    plans = _tower(0, 0, (100.0, 100.0), 60, 10.0) + _tower(60, 1, (100.0, 100.0), 0, 4.0)
    # A second component straight on top of the first, printed along the same axis.
    plans += [_square(60 + i, 1, np.array([100.0, 100.0, 12.2 + 0.2 * i]), UP, 4.0) for i in range(20)]
    report = check_collisions(Toolpaths(tuple(plans)), PROFILE, clearance_mm=0.5)
    assert report.ok and report.count == 0 and report.collisions == ()
    assert report.checked_layers == 80


def test_a_component_beside_a_taller_one_hits_it() -> None:
    """A 20 mm tower, then a second component 4 mm beside it: the tip cone reaches the tower."""
    tower = _tower(0, 0, (100.0, 100.0), 100, 6.0)  # x in 97..103
    ends = [np.array([[107.0, 80.0, z], [107.0, 120.0, z]]) for z in (0.2, 0.4, 0.6)]
    line = [LayerPlan(100 + i, pts[0, 2], 0.2, (Extrusion(Role.SKIN, pts, 0.4, 0.2),), 1) for i, pts in enumerate(ends)]
    report = check_collisions(Toolpaths((*tower, *line)), PROFILE, clearance_mm=0.5)
    assert report.count == 3 and report.checked_layers == 103
    first = report.collisions[0]
    assert (first.component, first.layer_index, first.kind) == (1, 100, "printed")
    # The point is on the tower's side facing the line, above the line's layer; the line has no sample
    # points of its own between its ends, so this also checks the sampling along the paths.
    assert first.point[0] == pytest.approx(103.0) and first.point[2] > 0.2 and 95.0 < first.point[1] < 105.0
    tip_to_tower = math.hypot(107.0 - 103.0, first.point[2] - 0.2)
    assert first.distance_mm == pytest.approx(tip_to_tower, abs=0.6)
    assert "component 1, layer 100" in first.message() and "material printed before" in first.message()


def test_the_carriage_catches_what_the_cone_misses() -> None:
    tower = _tower(0, 0, (100.0, 100.0), 100, 6.0)
    beside = [_square(100 + i, 1, np.array([118.0, 100.0, 0.2 * (i + 1)]), UP, 4.0) for i in range(3)]
    report = check_collisions(Toolpaths((*tower, *beside)), PROFILE, clearance_mm=0.5)
    # 13 mm from the tower: beyond the cone (at most 8 tan 40 = 6.7 mm), inside the 25 mm carriage.
    assert report.count == 3 and {c.kind for c in report.collisions} == {"printed"}
    assert all(c.point[2] > 8.0 for c in report.collisions)
    far = [_square(100 + i, 1, np.array([140.0, 100.0, 0.2 * (i + 1)]), UP, 4.0) for i in range(3)]
    assert check_collisions(Toolpaths((*tower, *far)), PROFILE, clearance_mm=0.5).ok


def test_clearance_grows_the_body() -> None:
    """A tower only 1 mm taller than the next component's layer, 3 mm away: clear until the clearance is large."""
    tower = _tower(0, 0, (100.0, 100.0), 6, 6.0)  # top at z = 1.2, x up to 103
    beside = [_square(6, 1, np.array([108.0, 100.0, 0.2]), UP, 4.0)]  # wall at x = 106
    toolpaths = Toolpaths((*tower, *beside))
    # Cone radius at 1 mm is 0.84 mm; the tower's wall bead adds 0.2 mm.
    assert check_collisions(toolpaths, PROFILE, clearance_mm=0.5).ok
    hit = check_collisions(toolpaths, PROFILE, clearance_mm=2.5)
    assert hit.count == 1 and hit.collisions[0].layer_index == 6


def _tilted_branch(post_top: float) -> Toolpaths:
    """A post up to ``post_top``, then a branch leaving its top +X edge, printed tilted 80 degrees."""
    post = _tower(0, 0, (100.0, 100.0), round(post_top / 0.2), 10.0)
    n = np.array([math.sin(math.radians(80.0)), 0.0, math.cos(math.radians(80.0))])
    start = np.array([105.0, 100.0, post_top])
    branch = [_square(len(post) + i, 1, start + 0.2 * (i + 1) * n, n, 4.0) for i in range(4)]
    return Toolpaths((*post, *branch))


def test_a_low_tilted_component_would_dip_into_the_table() -> None:
    report = check_collisions(_tilted_branch(4.0), PROFILE, clearance_mm=0.5)
    assert report.count == 4
    assert {(c.component, c.kind) for c in report.collisions} == {(1, "table")}
    assert all(c.point[2] == 0.0 and math.hypot(c.point[0] - 100, c.point[1] - 100) <= 60.0 for c in report.collisions)
    assert "the table" in report.collisions[0].message()
    # High enough up, the carriage's lower side (25 mm from the axis) clears the table.
    assert check_collisions(_tilted_branch(40.0), PROFILE, clearance_mm=0.5).ok


def test_no_table_on_a_three_axis_profile() -> None:
    report = check_collisions(_tilted_branch(4.0), load_profile("generic-3axis"), clearance_mm=0.5)
    assert report.ok and report.checked_layers == 24


def test_a_layer_printed_under_an_earlier_one_hits_it() -> None:
    """Layers of one component out of order: the second layer goes below the first."""
    plans = (
        _square(0, 0, np.array([100.0, 100.0, 2.0]), UP, 8.0),
        _square(1, 0, np.array([100.0, 100.0, 0.2]), UP, 8.0),
    )
    report = check_collisions(Toolpaths(plans), PROFILE, clearance_mm=0.5)
    assert report.count == 1 and report.collisions[0] == Collision(0, 1, "printed", report.collisions[0].point, 1.8)


def test_body_radius_is_the_cone_then_the_carriage() -> None:
    body = NozzleBody(
        tip_cone_half_angle_deg=45.0, cone_length_mm=5.0, carriage_radius_mm=20.0, carriage_height_mm=30.0
    )
    radius = body_radius_mm(body, np.array([-1.0, 0.0, 2.0, 5.0, 5.1, 30.0, 30.1]))
    assert radius == pytest.approx([0.0, 0.0, 2.0, 5.0, 20.0, 20.0, 0.0])


def test_empty_toolpaths() -> None:
    report = check_collisions(Toolpaths((LayerPlan(0, 0.2, 0.2, ()),)), PROFILE, clearance_mm=0.5)
    assert report.ok and report.checked_layers == 0


def test_a_travel_over_a_taller_component_hits_it() -> None:
    """A 2 mm post rises 3 mm above the next component's layers, midway between its two squares, 24 mm
    apart: the body at every extrusion point clears it, but the travel between the squares runs through it."""
    post = _tower(0, 0, (100.0, 100.0), 25, 2.0)
    plans = list(post)
    for i in range(10):
        z = 0.2 * (i + 1)
        left, right = (_square(25 + i, 1, np.array([x, 100.0, z]), UP, 4.0).moves[0] for x in (88.0, 112.0))
        moves = (left, Travel(right.points[0], retract=True), right)
        plans.append(LayerPlan(25 + i, z, 0.2, moves, 1, UP))
    report = check_collisions(Toolpaths(tuple(plans)), PROFILE, clearance_mm=0.5)
    assert report.count == 10
    first = report.collisions[0]
    assert (first.component, first.layer_index, first.kind) == (1, 25, "printed")
    assert abs(first.point[0] - 100.0) <= 1.0 + 0.5 and first.point[2] > 2.0
    # Without the travel, nothing is hit: the squares alone are clear of the post.
    alone = [LayerPlan(p.index, p.z_mm, 0.2, (p.moves[0],), 1, UP) for p in plans[25:]]
    assert check_collisions(Toolpaths((*post, *alone)), PROFILE, clearance_mm=0.5).ok
