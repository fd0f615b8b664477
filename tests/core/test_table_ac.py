"""TableAC kinematics (xyzac-trt): the convention of issue 5, angle choice, limits and the header."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pentaslice.kinematics import Cartesian, TableAC, kinematics_for
from pentaslice.kinematics.table_ac import nearest_turn_deg, rotation_x, rotation_z
from pentaslice_contracts.errors import MeshError
from pentaslice_contracts.profiles import PrinterProfile, TableAxes, load_profile

coordinate = st.floats(-150.0, 150.0, allow_nan=False)
angle = st.floats(-90.0, 90.0, allow_nan=False)
turn = st.floats(-720.0, 720.0, allow_nan=False)
sign = st.sampled_from([1, -1])


@st.composite
def machines(draw: st.DrawFn) -> TableAC:
    a = (draw(coordinate), draw(coordinate), draw(coordinate))
    c = (draw(coordinate), draw(coordinate), draw(coordinate))
    return TableAC(a, c, draw(sign), draw(sign))


@st.composite
def directions(draw: st.DrawFn, max_tilt_deg: float = 89.0) -> np.ndarray:
    """Unit vectors within ``max_tilt_deg`` of +Z."""
    tilt = math.radians(draw(st.floats(0.0, max_tilt_deg)))
    heading = math.radians(draw(st.floats(-180.0, 180.0)))
    return np.array([math.sin(tilt) * math.cos(heading), math.sin(tilt) * math.sin(heading), math.cos(tilt)])


def test_profile_gives_the_table_machine() -> None:
    profile = load_profile("five-axis-ac")
    kin = kinematics_for(profile)
    assert isinstance(kin, TableAC)
    assert kin.volume == Cartesian(200, 200, 200)
    assert kin.axis_letters == ("X", "Y", "Z", "A", "C")
    assert kin.describe() == {
        "type": "xyzac-trt",
        "a_axis_point": [100.0, 100.0, 0.0],
        "c_axis_point": [100.0, 100.0, 0.0],
        "a_sign": 1,
        "c_sign": 1,
    }
    assert TableAC.from_description(kin.describe()).describe() == kin.describe()
    assert profile.nozzle_diameter_mm == 0.3 and profile.filament_diameter_mm == 1.75


def test_a_table_machine_needs_its_table() -> None:
    with pytest.raises(ValueError, match="needs a 'table'"):
        PrinterProfile(name="t", kinematics="xyzac-trt")
    table = TableAxes(a_axis_point_mm=(0, 0, 0), c_axis_point_mm=(0, 0, 0))
    assert isinstance(kinematics_for(PrinterProfile(name="t", kinematics="xyzac-trt", table=table)), TableAC)


def test_the_formula_of_the_convention() -> None:
    """q = a + Rx(sA*A) ((c - a) + Rz(sC*C) (p - c)), written out for one point."""
    kin = TableAC((10.0, 20.0, 5.0), (12.0, 18.0, 7.0), a_sign=-1, c_sign=1)
    p = np.array([3.0, -4.0, 9.0])
    a, c = np.array(kin.a_axis_point), np.array(kin.c_axis_point)
    expected = a + rotation_x(-30.0) @ ((c - a) + rotation_z(50.0) @ (p - c))
    assert np.allclose(kin.to_machine(p[None], 30.0, 50.0)[0], expected)
    # A positive right-handed A about +X turns +Y into +Z.
    assert np.allclose(rotation_x(90.0) @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    assert np.allclose(rotation_z(90.0) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])


@settings(max_examples=150, deadline=None)
@given(machines(), angle, turn, st.lists(st.tuples(coordinate, coordinate, coordinate), min_size=1, max_size=8))
def test_to_machine_then_back_is_the_identity(
    kin: TableAC, a_deg: float, c_deg: float, points: list[tuple[float, float, float]]
) -> None:
    p = np.array(points)
    assert np.allclose(kin.to_part(kin.to_machine(p, a_deg, c_deg), a_deg, c_deg), p, atol=1e-9)


@settings(max_examples=150, deadline=None)
@given(machines(), directions(), turn)
def test_the_angles_for_a_direction_point_the_tool_along_it(kin: TableAC, n: np.ndarray, previous: float) -> None:
    a_deg, c_deg = kin.angles_for(n, previous)
    # Within 1e-7 of +Z the direction counts as straight up (A = 0, C kept).
    assert np.allclose(kin.tool_axis(a_deg, c_deg), n, atol=1e-7)
    # ...and the table turns that direction to machine +Z: the layer is flat on the machine.
    assert np.allclose(kin.rotation(a_deg, c_deg) @ n, [0.0, 0.0, 1.0], atol=1e-7)
    assert abs(c_deg - previous) <= 180.0 + 1e-9
    assert kin.a_min_deg <= a_deg <= kin.a_max_deg


@settings(max_examples=100, deadline=None)
@given(machines(), angle, turn)
def test_the_tool_axis_maps_to_machine_z(kin: TableAC, a_deg: float, c_deg: float) -> None:
    """Two points one apart along the tool axis end up one apart along machine Z."""
    p = np.array([[1.0, 2.0, 3.0]])
    q = kin.to_machine(np.vstack([p, p + kin.tool_axis(a_deg, c_deg)]), a_deg, c_deg)
    assert np.allclose(q[1] - q[0], [0.0, 0.0, 1.0], atol=1e-9)


def test_the_issue_rule_for_the_branches() -> None:
    kin = TableAC((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    s = math.sin(math.radians(30.0))
    toward_x = np.array([s, 0.0, math.cos(math.radians(30.0))])
    assert kin.angles_for(toward_x, 0.0) == pytest.approx((30.0, 90.0))
    # From C = 250 the other branch (-30, 270) is 20 degrees away, the first (30, 450) 200.
    assert kin.angles_for(toward_x, 250.0) == pytest.approx((-30.0, 270.0))
    # C unwraps to the turn nearest the previous one instead of jumping by 360.
    assert kin.angles_for(toward_x, 800.0) == pytest.approx((30.0, 810.0))
    # With only positive A allowed, the first branch is taken even though C moves more.
    one_sided = TableAC((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), a_min_deg=0.0)
    assert one_sided.angles_for(toward_x, 250.0) == pytest.approx((30.0, 90.0))


def test_straight_up_keeps_the_previous_c() -> None:
    kin = TableAC((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert kin.angles_for(np.array([0.0, 0.0, 1.0]), 123.4) == (0.0, 123.4)
    assert kin.angles_for(np.array([1e-9, 0.0, 1.0]), -40.0) == (0.0, -40.0)


def test_signs_flip_the_angles() -> None:
    n = np.array([0.0, math.sin(math.radians(20.0)), math.cos(math.radians(20.0))])
    assert TableAC((0, 0, 0), (0, 0, 0)).angles_for(n, 0.0) == pytest.approx((20.0, 0.0))
    assert TableAC((0, 0, 0), (0, 0, 0), a_sign=-1).angles_for(n, 0.0) == pytest.approx((-20.0, 0.0))
    n_x = np.array([math.sin(math.radians(20.0)), 0.0, math.cos(math.radians(20.0))])
    assert TableAC((0, 0, 0), (0, 0, 0), c_sign=-1).angles_for(n_x, 0.0) == pytest.approx((20.0, -90.0))


def test_an_unreachable_direction_names_it_and_the_limit() -> None:
    kin = TableAC((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), a_min_deg=-45.0, a_max_deg=45.0)
    with pytest.raises(MeshError, match=r"\(0\.866, 0\.000, 0\.500\).*tilted 60\.0 degrees.*-45\.\.45"):
        kin.angles_for(np.array([math.sqrt(3.0) / 2.0, 0.0, 0.5]), 0.0)
    with pytest.raises(MeshError, match=r"tilted 180\.0"):
        TableAC((0, 0, 0), (0, 0, 0)).angles_for(np.array([0.0, 0.0, -1.0]), 0.0)
    with pytest.raises(MeshError, match="non-zero"):
        kin.angles_for(np.zeros(3), 0.0)
    kin.check_angles(45.0)
    with pytest.raises(MeshError, match=r"A = 50\.000"):
        kin.check_angles(50.0)


def test_limits_are_the_machine_volume() -> None:
    kin = kinematics_for(load_profile("five-axis-ac"))
    kin.check_limits(np.array([[0.0, 0.0, 0.0], [200.0, 200.0, 200.0]]))
    with pytest.raises(MeshError, match=r"Z reaches -1\.00 mm"):
        kin.check_limits(np.array([[10.0, 10.0, -1.0]]))
    TableAC((0, 0, 0), (0, 0, 0)).check_limits(np.array([[1e6, 0.0, 0.0]]))  # no volume: nothing to check


def test_the_protocol_poses() -> None:
    kin = TableAC((100.0, 100.0, 0.0), (100.0, 100.0, 0.0))
    n = np.array([0.0, -0.6, 0.8])
    pose = kin.pose_for(n, (0.0, 10.0))
    assert pose == pytest.approx(kin.angles_for(n, 10.0))
    points = np.array([[100.0, 90.0, 5.0]])
    assert np.array_equal(kin.place(points, pose), kin.to_machine(points, *pose))
    flat = Cartesian(200, 200, 200)
    assert flat.pose_for(np.array([0.0, 0.0, 1.0])) == ()
    assert np.array_equal(flat.place(points, ()), points)
    with pytest.raises(MeshError, match="3-axis"):
        flat.pose_for(n)


def test_rotation_time_takes_the_slower_axis() -> None:
    kin = TableAC((0, 0, 0), (0, 0, 0), max_speed_a_deg_s=30.0, max_speed_c_deg_s=90.0)
    assert kin.rotation_time_s(0.0, 0.0, 30.0, 0.0) == pytest.approx(1.0)
    assert kin.rotation_time_s(0.0, 0.0, 0.0, 180.0) == pytest.approx(2.0)
    assert kin.rotation_time_s(10.0, 50.0, 10.0, 50.0) == 0.0


@pytest.mark.parametrize(
    ("value", "reference", "expected"), [(350.0, 0.0, -10.0), (10.0, 720.0, 730.0), (-170, 170, 190)]
)
def test_nearest_turn(value: float, reference: float, expected: float) -> None:
    assert nearest_turn_deg(value, reference) == pytest.approx(expected)
