"""write_gcode on a table machine (xyzac-trt): 3+2 output, table moves between components, read back."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from pentaslice.gcode_reader import GcodeMoves, in_part_coordinates, read_gcode
from pentaslice.kinematics import TableAC, kinematics_for
from pentaslice.stages.gcode import write_gcode
from pentaslice.toolpaths import Extrusion, LayerPlan, Role, Toolpaths, Travel
from pentaslice_contracts.errors import MeshError
from pentaslice_contracts.profiles import load_profile
from pentaslice_contracts.settings import GcodeSettings

PROFILE = load_profile("five-axis-ac")
CENTRE = np.array([100.0, 100.0, 0.0])
BRANCH = np.array([math.sin(math.radians(35.0)) * math.cos(0.6), math.sin(math.radians(35.0)) * math.sin(0.6), 0.0])
BRANCH[2] = math.cos(math.radians(35.0))


def _frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, n)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def _layer(index: int, component: int, origin: np.ndarray, n: np.ndarray, d: float, size: float) -> LayerPlan:
    """A square wall and an infill zigzag on the plane n.p = n.origin + d, centred above ``origin``."""
    u, v = _frame(n)
    centre = origin + d * n
    ring = np.array([centre + size / 2 * (a * u + b * v) for a, b in [(-1, -1), (1, -1), (1, 1), (-1, 1), (-1, -1)]])
    zig = np.array([centre + size / 3 * (a * u + b * v) for a, b in [(-1, -1), (1, -1), (1, 0), (-1, 0), (-1, 1)]])
    tilt = {"tool_axis": n}
    moves = (
        Travel(ring[0], retract=True),
        Extrusion(Role.OUTER_WALL, ring, 0.33, 0.2, **tilt),
        Travel(zig[0], retract=True),
        Extrusion(Role.INFILL, zig, 0.33, 0.2, **tilt),
    )
    return LayerPlan(index, float(n @ centre), 0.2, moves, component, n)


def _two_components(base_layers: int = 10, branch_layers: int = 8, branch: np.ndarray = BRANCH) -> Toolpaths:
    up = np.array([0.0, 0.0, 1.0])
    plans = [_layer(i, 0, CENTRE, up, 0.2 * (i + 1), 12.0) for i in range(base_layers)]
    top = CENTRE + np.array([0.0, 0.0, 0.2 * base_layers])
    plans += [_layer(base_layers + i, 1, top, branch, 0.2 * (i + 1), 6.0) for i in range(branch_layers)]
    return Toolpaths(tuple(plans))


def _extrusion_ends(toolpaths: Toolpaths) -> np.ndarray:
    ends = [m.points[1:] for plan in toolpaths.layers for m in plan.moves if isinstance(m, Extrusion)]
    return np.concatenate(ends)


def _written(toolpaths: Toolpaths, settings: GcodeSettings | None = None, **kw: float) -> tuple[str, GcodeMoves]:
    text = write_gcode(toolpaths, settings or GcodeSettings(), PROFILE, **kw).text
    return text, read_gcode(text)


def test_header_names_the_kinematics_and_the_safe_height() -> None:
    program = write_gcode(_two_components(), GcodeSettings(), PROFILE, safe_lift_mm=7.0)
    [line] = [x for x in program.text.splitlines() if x.startswith("; pentaslice:kinematics ")]
    described = json.loads(line.split(" ", 2)[2])
    assert described == {
        "type": "xyzac-trt",
        "a_axis_point": [100.0, 100.0, 0.0],
        "c_axis_point": [100.0, 100.0, 0.0],
        "a_sign": 1,
        "c_sign": 1,
    }
    moves = read_gcode(program.text)
    assert moves.kinematics == described
    # The 60 mm table rim bounds every pose at 67 mm, but the nozzle turns over the small part's centre:
    # only the table within the carriage's reach rises under it.
    assert program.safe_z_mm is not None and 7.0 + 2.0 < program.safe_z_mm < 60.0 + 7.0
    assert float(moves.metadata["safe_z_mm"]) == pytest.approx(program.safe_z_mm, abs=1e-3)
    assert moves.end[moves.table_moves][0, 2] == pytest.approx(program.safe_z_mm, abs=1e-3)
    assert [(p.component, p.first_layer, p.layer_count) for p in program.poses] == [(0, 0, 10), (1, 10, 8)]
    a_deg, c_deg = program.poses[1].a_deg, program.poses[1].c_deg
    assert a_deg == pytest.approx(35.0) and np.allclose(kinematics_for(PROFILE).tool_axis(a_deg, c_deg), BRANCH)
    comments = [x for x in program.text.splitlines() if x.startswith(";COMPONENT:")]
    assert comments == [";COMPONENT:0 A=0.000 C=0.000", f";COMPONENT:1 A={a_deg:.3f} C={c_deg:.3f}"]
    assert {"WALL-OUTER", "FILL"} <= set(moves.roles)


def test_the_table_turns_only_between_components_after_a_lift() -> None:
    _, moves = _written(_two_components(), safe_lift_mm=5.0)
    turns = np.flatnonzero(moves.table_moves)
    assert len(turns) == 1
    [turn] = turns
    assert moves.layer[turn] == 10 and moves.component[turn] == 1
    safe_z = moves.end[turn, 2]
    assert np.array_equal(moves.start[turn], moves.end[turn]) and safe_z >= 2.0 + 5.0
    # Between the last extrusion and the turn: a retraction and the lift, nothing extruding.
    last = np.flatnonzero(moves.extruding[:turn]).max()
    between = slice(last + 1, turn)
    assert not moves.extruding[between].any() and moves.e[between].sum() < 0.0
    assert moves.end[turn - 1, 2] == pytest.approx(safe_z)
    # Every extrusion is printed in its component's pose, and no axis turns while extruding.
    poses = {0: (0.0, 0.0), 1: tuple(moves.rotary_end[turn])}
    extruding = moves.extruding
    for component, pose in poses.items():
        rows = extruding & (moves.component == component)
        assert rows.any() and np.allclose(moves.rotary_start[rows], pose) and np.allclose(moves.rotary_end[rows], pose)
    # After the turn the nozzle moves above the next first point at the safe height, then down.
    assert moves.end[turn + 1, 2] == pytest.approx(safe_z) and moves.end[turn + 2, 2] < 5.0
    assert np.array_equal(moves.end[turn + 2, :2], moves.end[turn + 1, :2])


def test_machine_coordinates_map_back_to_the_input_points() -> None:
    toolpaths = _two_components()
    _, moves = _written(toolpaths)
    part = in_part_coordinates(moves)
    assert part.frame == "part"
    _, ends = part.segments()
    assert np.allclose(ends, _extrusion_ends(toolpaths), atol=2e-3)
    # In machine coordinates each layer is flat: one Z per layer.
    for layer in range(18):
        rows = moves.extruding & (moves.layer == layer)
        assert np.ptp(moves.end[rows, 2]) < 1e-9


def test_absolute_extrusion_and_arcs_work_in_machine_coordinates() -> None:
    up = np.array([0.0, 0.0, 1.0])
    base = [_layer(i, 0, CENTRE, up, 0.2 * (i + 1), 12.0) for i in range(3)]
    u, v = _frame(BRANCH)
    top = CENTRE + np.array([0.0, 0.0, 0.6])
    angles = np.linspace(0.0, 2.0 * np.pi, 73)
    circles = []
    for i in range(3):
        centre = top + 0.2 * (i + 1) * BRANCH
        ring = centre + 3.0 * (np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v)
        circles.append(LayerPlan(3 + i, 0.0, 0.2, (Extrusion(Role.OUTER_WALL, ring, 0.33, 0.2, BRANCH),), 1, BRANCH))
    toolpaths = Toolpaths((*base, *circles))
    plain = write_gcode(toolpaths, GcodeSettings(), PROFILE)
    arcs = write_gcode(toolpaths, GcodeSettings(arc_fitting=True, relative_e=False), PROFILE)
    assert "G2 " in arcs.text or "G3 " in arcs.text
    assert arcs.estimate.filament_mm == pytest.approx(plain.estimate.filament_mm, rel=1e-3)
    part = in_part_coordinates(read_gcode(arcs.text, arc_tolerance_mm=1e-4))
    rows = part.extruding & (part.component == 1)
    radial = part.end[rows] - (top + 0.2 * np.round((part.end[rows] - top) @ BRANCH / 0.2)[:, None] * BRANCH)
    assert np.allclose(np.linalg.norm(radial, axis=1), 3.0, atol=0.03)


def test_the_estimate_includes_the_table_moves_and_the_lifts() -> None:
    toolpaths = _two_components()
    base = write_gcode(toolpaths, GcodeSettings(), PROFILE, safe_lift_mm=5.0)
    slow_table = PROFILE.model_copy(
        update={"table": PROFILE.table.model_copy(update={"max_speed_a_deg_s": 5.0, "max_speed_c_deg_s": 5.0})}
    )
    slow = write_gcode(toolpaths, GcodeSettings(), slow_table, safe_lift_mm=5.0)
    pose = base.poses[1]
    fast_turn = TableAC.from_profile(PROFILE).rotation_time_s(0.0, 0.0, pose.a_deg, pose.c_deg)
    slow_turn = TableAC.from_profile(slow_table).rotation_time_s(0.0, 0.0, pose.a_deg, pose.c_deg)
    assert slow_turn > 5.0
    extra = slow.estimate.print_time_s - base.estimate.print_time_s
    assert extra == pytest.approx(slow_turn - fast_turn, rel=1e-6)
    assert slow.estimate.layer_times_s[10] - base.estimate.layer_times_s[10] == pytest.approx(extra, rel=1e-6)
    # Lifting 40 mm higher costs the 80 mm of Z travel at the profile's 10 mm/s at least.
    high = write_gcode(toolpaths, GcodeSettings(), PROFILE, safe_lift_mm=45.0)
    assert high.estimate.print_time_s - base.estimate.print_time_s >= 80.0 / 10.0


def test_first_layer_rules_apply_to_the_programs_first_layer_only() -> None:
    settings = GcodeSettings(
        first_layer_speed_mm_s=15, outer_wall_speed_mm_s=40, infill_speed_mm_s=40, min_layer_time_s=0
    )
    text, moves = _written(_two_components(), settings)
    speeds = {
        layer: set(np.round(moves.feedrate_mm_s[moves.extruding & (moves.layer == layer)], 3)) for layer in (0, 1, 10)
    }
    assert speeds == {0: {15.0}, 1: {40.0}, 10: {40.0}}
    fans = [(layer, cmd) for layer, cmd in moves.commands if cmd.startswith(("M106", "M107"))]
    # The last M107 is the end template's.
    assert fans == [(0, "M107"), (1, "M106 S255"), (17, "M107")]
    assert text.index("M107", text.index(";LAYER:17")) > text.index("M104 S0")


def test_c_unwraps_across_components() -> None:
    """Four branches around the base: C moves by less than half a turn each time and never wraps back."""
    up = np.array([0.0, 0.0, 1.0])
    plans = [_layer(i, 0, CENTRE, up, 0.2 * (i + 1), 12.0) for i in range(4)]
    top = CENTRE + np.array([0.0, 0.0, 0.8])
    for k, heading_deg in enumerate([80.0, 170.0, 260.0, 350.0, 80.0]):
        h = math.radians(heading_deg)
        n = np.array([0.5 * math.sin(h), 0.5 * math.cos(h), math.sqrt(0.75)])
        plans += [_layer(len(plans) + i, k + 1, top, n, 0.2 * (i + 1), 4.0) for i in range(2)]
    program = write_gcode(Toolpaths(tuple(plans)), GcodeSettings(), PROFILE)
    turns = [float(p.c_deg) for p in program.poses]
    assert all(abs(b - a) <= 180.0 for a, b in itertools.pairwise(turns))
    assert all(abs(p.a_deg) == pytest.approx(30.0) for p in program.poses[1:])
    moves = read_gcode(program.text)
    assert np.count_nonzero(moves.table_moves) == 5
    assert np.allclose(moves.rotary_end[moves.table_moves][:, 1], turns[1:])
    # Each turn at the first layer of a component, with the nozzle at the safe height.
    assert moves.layer[moves.table_moves].tolist() == [p.first_layer for p in program.poses[1:]]
    # The header names the highest of the turns' lifts.
    assert program.safe_z_mm is not None
    assert moves.end[moves.table_moves, 2].max() == pytest.approx(program.safe_z_mm, abs=1e-3)


def test_limits_are_errors() -> None:
    flat = np.array([math.sin(math.radians(95.0)), 0.0, math.cos(math.radians(95.0))])
    with pytest.raises(MeshError, match=r"component 1: build direction .*tilted 95\.0 degrees.*-90\.\.90"):
        write_gcode(_two_components(branch=flat), GcodeSettings(), PROFILE)
    far = Toolpaths(
        tuple(_layer(i, 0, CENTRE + np.array([95.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), 0.2, 12.0) for i in range(2))
    )
    with pytest.raises(MeshError, match=r"X reaches 201\.00 mm"):
        write_gcode(far, GcodeSettings(), PROFILE)
    with pytest.raises(MeshError, match=r"Z = 2\d\d\.\d mm .* reaches 200 mm"):
        write_gcode(_two_components(), GcodeSettings(), PROFILE, safe_lift_mm=190.0)
    mixed = _two_components()
    plan = mixed.layers[12]
    wrong = Extrusion(Role.SKIN, plan.moves[1].points, 0.33, 0.2, tool_axis=np.array([0.0, 0.0, 1.0]))
    layers = (
        *mixed.layers[:12],
        LayerPlan(plan.index, plan.z_mm, 0.2, (wrong,), 1, plan.tool_axis),
        *mixed.layers[13:],
    )
    with pytest.raises(MeshError, match="layer 12 of component 1 tilts the tool differently"):
        write_gcode(Toolpaths(layers), GcodeSettings(), PROFILE)
    with pytest.raises(MeshError, match="3-axis"):
        write_gcode(_two_components(), GcodeSettings(), load_profile("generic-3axis"))


def test_a_tilted_first_component_lifts_before_turning() -> None:
    n = np.array([0.0, math.sin(math.radians(20.0)), math.cos(math.radians(20.0))])
    tilted = Toolpaths(tuple(_layer(i, 3, CENTRE + np.array([0.0, 0.0, 2.0]), n, 0.2 * (i + 1), 8.0) for i in range(3)))
    text = write_gcode(tilted, GcodeSettings(), PROFILE).text
    body = text[text.index(";LAYER:0") :].splitlines()
    start = body.index(";COMPONENT:3 A=20.000 C=0.000")
    assert body[start + 1].startswith("G0 Z65.000") and body[start + 2].startswith("G0 A20.000 C0.000")
    moves = read_gcode(text)
    assert np.allclose(in_part_coordinates(moves).segments()[1], _extrusion_ends(tilted), atol=2e-3)


def test_three_axis_files_read_as_before() -> None:
    moves = read_gcode('; pentaslice:kinematics {"type": "xyz"}\nG1 X1 Y1 E1\nG1 X2 Y1 E1\n')
    assert moves.kinematics == {"type": "xyz"} and not moves.table_moves.any()
    assert np.all(moves.rotary_end == 0.0) and np.all(moves.component == -1)
    assert in_part_coordinates(moves) is moves
    turned = read_gcode("G1 X1 Y1\nG0 A10 C-20\nG91\nG0 C5\nG90\nG92 A0\nG0 A3\n")
    assert turned.rotary_end.tolist() == [[0.0, 0.0], [10.0, -20.0], [10.0, -15.0], [3.0, -15.0]]
    assert turned.table_moves.tolist() == [False, True, True, True]


def _dense(points: np.ndarray, spacing: float) -> np.ndarray:
    """Points along the segments starts[i] -> ends[i] ((2, k, 3)), at most ``spacing`` apart."""
    starts, ends = points
    pieces = np.maximum(np.ceil(np.linalg.norm(ends - starts, axis=1) / spacing), 1).astype(int)
    seg = np.repeat(np.arange(len(starts)), pieces + 1)
    t = np.concatenate([np.linspace(0.0, 1.0, k + 1) for k in pieces])
    return starts[seg] + t[:, None] * (ends - starts)[seg]


def _table_top(spacing: float) -> np.ndarray:
    ticks = np.arange(-60.0, 60.0 + spacing / 2, spacing)
    gx, gy = np.meshgrid(ticks, ticks)
    disc = np.column_stack([gx.ravel(), gy.ravel()])
    disc = disc[np.hypot(disc[:, 0], disc[:, 1]) <= 60.0]
    angles = np.linspace(0.0, 2.0 * np.pi, 2000, endpoint=False)
    flat = np.concatenate([disc, 60.0 * np.column_stack([np.cos(angles), np.sin(angles)])]) + CENTRE[:2]
    return np.column_stack([flat, np.zeros(len(flat))])


def _assert_turns_clear(text: str, lift_mm: float) -> list[float]:
    """Every table move, read back, keeps the nozzle body (grown by nothing, lowered by ``lift_mm``) off
    the printed material and the table, sampled far finer than the writer does, through the whole turn
    and the travel after it. Returns the heights of the turns."""
    body = PROFILE.nozzle_body
    tan_half = math.tan(math.radians(body.tip_cone_half_angle_deg))
    reach = max(body.carriage_radius_mm, body.cone_length_mm * tan_half)
    kinematics = TableAC.from_profile(PROFILE)
    moves = read_gcode(text)
    part = in_part_coordinates(moves)
    table = _table_top(1.0)
    heights = []
    for turn in np.flatnonzero(moves.table_moves):
        printed = part.extruding & (np.arange(len(part.e)) < turn)
        if not printed.any():
            continue
        obstacles = np.concatenate([_dense(np.stack([part.start[printed], part.end[printed]]), 0.5), table])
        tip = moves.end[turn]
        (a0, c0), (a1, c1) = moves.rotary_start[turn], moves.rotary_end[turn]
        travel = moves.end[turn + 1]
        poses = [(a0 + t * (a1 - a0), c0 + t * (c1 - c0), tip) for t in np.linspace(0.0, 1.0, 361)]
        poses += [(a1, c1, tip + t * (travel - tip)) for t in np.linspace(0.0, 1.0, 101)]
        for a_deg, c_deg, nozzle in poses:
            machine = kinematics.to_machine(obstacles, a_deg, c_deg)
            rho = np.hypot(machine[:, 0] - nozzle[0], machine[:, 1] - nozzle[1])
            above = machine[:, 2] - (nozzle[2] - lift_mm)
            underside = np.where(rho <= body.cone_length_mm * tan_half, rho / tan_half, body.cone_length_mm)
            inside = (rho <= reach) & (above > underside + 1e-6)
            assert not inside.any(), f"the body hits {machine[inside][0]} turning to A={a_deg:.1f} C={c_deg:.1f}"
        heights.append(float(tip[2]))
    return heights


def _branches_around(heights_mm: list[float]) -> Toolpaths:
    """A base and a branch (30 degrees off vertical) every 90 degrees of heading, as tall as given."""
    up = np.array([0.0, 0.0, 1.0])
    plans = [_layer(i, 0, CENTRE, up, 0.2 * (i + 1), 12.0) for i in range(4)]
    top = CENTRE + np.array([0.0, 0.0, 0.8])
    for k, length in enumerate(heights_mm):
        h = math.radians(80.0 + 90.0 * k)
        n = np.array([0.5 * math.sin(h), 0.5 * math.cos(h), math.sqrt(0.75)])
        plans += [_layer(len(plans) + i, k + 1, top, n, 0.2 * (i + 1), 4.0) for i in range(round(length / 0.2))]
    return Toolpaths(tuple(plans))


def test_each_turn_lifts_only_as_high_as_what_turns_under_the_nozzle() -> None:
    """The lift clears the nozzle body over the whole turn and the travel after it, by the lift setting,
    and no more than it must: a taller branch turning under the nozzle raises it, and the sphere bound
    (table rim plus lift, 65 mm) is never needed for these small parts."""
    short = write_gcode(_branches_around([2.0, 2.0, 2.0, 2.0]), GcodeSettings(), PROFILE, safe_lift_mm=5.0)
    tall = write_gcode(_branches_around([2.0, 16.0, 2.0, 16.0]), GcodeSettings(), PROFILE, safe_lift_mm=5.0)
    low, high = _assert_turns_clear(short.text, 5.0), _assert_turns_clear(tall.text, 5.0)
    assert len(low) == len(high) == 4 and max(low) < 30.0 and max(high) < 65.0
    # After a 16 mm branch, the turn starts with the nozzle at its top: at least 16 cos 30 + 5 mm up.
    assert high[2] > low[2] + 5.0 and high[2] >= 0.8 + 16.0 * math.sqrt(0.75) + 5.0
    assert _assert_turns_clear(write_gcode(_two_components(), GcodeSettings(), PROFILE).text, 5.0)
