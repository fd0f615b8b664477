"""write_gcode: extrusion amounts, extruder modes, retraction, speeds, temperatures, fan, templates, comments."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pentaslice import __version__
from pentaslice.gcode_reader import read_gcode
from pentaslice.stages.gcode import TEMPLATE_VARIABLES, write_gcode
from pentaslice.stages.gcode.estimate import Motion, move_times_s
from pentaslice.toolpaths import Extrusion, LayerPlan, Role, Toolpaths, Travel, bead_area_mm2
from pentaslice_contracts.errors import MeshError, SettingsError
from pentaslice_contracts.profiles import PrinterProfile
from pentaslice_contracts.settings import GcodeSettings

PROFILE = PrinterProfile(name="test")
FILAMENT_AREA = math.pi * (1.75 / 2) ** 2
GCODE_STATS = Path(__file__).resolve().parents[3] / "shared" / "bench" / "peers" / "gcode_stats.py"


def _square(z: float, size: float = 10.0, x0: float = 100.0, y0: float = 100.0) -> np.ndarray:
    corners = [(x0, y0), (x0 + size, y0), (x0 + size, y0 + size), (x0, y0 + size), (x0, y0)]
    return np.array([(x, y, z) for x, y in corners])


def _part(layers: int = 4, size: float = 20.0) -> Toolpaths:
    """Per layer: an outer and an inner wall square, an infill zigzag and a skin line, with travels."""
    plans = []
    for i in range(layers):
        z = round(0.2 * (i + 1), 6)
        outer = _square(z, size)
        inner = _square(z, size - 0.8, 100.4, 100.4)
        zig = np.array([(101, 101, z), (119, 101, z), (119, 103, z), (101, 103, z), (101, 105, z)])
        skin = np.array([(101, 110, z), (119, 110, z)])
        moves = (
            Travel(outer[0], retract=True),
            Extrusion(Role.OUTER_WALL, outer, 0.4, 0.2),
            Travel(inner[0]),
            Extrusion(Role.INNER_WALL, inner, 0.4, 0.2),
            Travel(zig[0], retract=True),
            Extrusion(Role.INFILL, zig, 0.4, 0.2),
            Travel(skin[0], retract=True, z_hop_mm=0.0),
            Extrusion(Role.SKIN, skin, 0.4, 0.2),
        )
        plans.append(LayerPlan(i, z, 0.2, moves))
    return Toolpaths(tuple(plans))


def _expected_filament(toolpaths: Toolpaths, multiplier: float = 1.0) -> float:
    return sum(
        m.length_mm * bead_area_mm2(m.width_mm, m.height_mm) * multiplier / FILAMENT_AREA
        for plan in toolpaths.layers
        for m in plan.moves
        if isinstance(m, Extrusion)
    )


def _layer_lines(text: str, layer: int) -> list[str]:
    """The lines of layer ``layer`` (from its ``;LAYER:`` comment to the next)."""
    lines = text.splitlines()
    start = lines.index(f";LAYER:{layer}")
    rest = lines[start + 1 :]
    stop = next((i for i, line in enumerate(rest) if line.startswith(";LAYER:")), len(rest))
    return rest[:stop]


def test_e_of_a_line_is_bead_area_times_length_over_filament_area() -> None:
    line = np.array([(100.0, 100.0, 0.2), (130.0, 100.0, 0.2)])
    toolpaths = Toolpaths((LayerPlan(0, 0.2, 0.2, (Travel(line[0]), Extrusion(Role.SKIN, line, 0.45, 0.2))),))
    for multiplier in (1.0, 1.07):
        program = write_gcode(toolpaths, GcodeSettings(extrusion_multiplier_ratio=multiplier), PROFILE)
        expected = 30.0 * ((0.45 - 0.2) * 0.2 + math.pi * 0.1**2) * multiplier / FILAMENT_AREA
        [e_word] = re.findall(r"^G1 X130\.000 Y100\.000 E([\d.]+)$", program.text, re.M)
        assert float(e_word) == pytest.approx(expected, abs=1e-5)
        assert program.estimate.filament_mm == pytest.approx(expected, rel=1e-12)
        assert program.estimate.filament_mm3 == pytest.approx(expected * FILAMENT_AREA, rel=1e-12)
        assert program.estimate.filament_g == pytest.approx(expected * FILAMENT_AREA / 1000 * 1.24, rel=1e-12)


def test_relative_and_absolute_extrusion_give_the_same_filament() -> None:
    toolpaths = _part()
    relative = write_gcode(toolpaths, GcodeSettings(relative_e=True), PROFILE)
    absolute = write_gcode(toolpaths, GcodeSettings(relative_e=False), PROFILE)
    assert "M83" in relative.text and "M82" not in relative.text
    assert "M82" in absolute.text and "M83" not in absolute.text
    assert absolute.text.count("G92 E0") >= len(toolpaths.layers)  # E restarts every layer
    rel, ab = read_gcode(relative.text), read_gcode(absolute.text)
    assert rel.extruded_mm == pytest.approx(_expected_filament(toolpaths), abs=1e-3)
    assert ab.extruded_mm == pytest.approx(rel.extruded_mm, abs=1e-3)
    assert ab.net_e_mm == pytest.approx(rel.net_e_mm, abs=1e-3)
    assert relative.estimate.print_time_s == pytest.approx(absolute.estimate.print_time_s, rel=1e-12)


@pytest.mark.parametrize("relative_e", [True, False])
def test_every_retraction_is_primed_back(relative_e: bool) -> None:
    toolpaths = _part()
    settings = GcodeSettings(relative_e=relative_e, retract_length_mm=1.5, retract_speed_mm_s=40)
    moves = read_gcode(write_gcode(toolpaths, settings, PROFILE).text)
    filament_only = np.all(moves.start == moves.end, axis=1) & (moves.e != 0)
    retracts, primes = moves.e[filament_only & (moves.e < 0)], moves.e[filament_only & (moves.e > 0)]
    assert len(retracts) == len(primes) == 3 * len(toolpaths.layers) - 1  # the very first travel needs none
    assert np.allclose(retracts, -1.5, atol=1e-5) and np.allclose(primes, 1.5, atol=1e-5)
    assert np.allclose(moves.feedrate_mm_s[filament_only], 40.0)
    assert moves.net_e_mm == pytest.approx(_expected_filament(toolpaths), abs=1e-3)
    # Nothing travels while the filament is pushed, and no travel extrudes.
    travels = moves.command == 0
    assert np.all(moves.e[travels] == 0)


def test_z_hop_lifts_over_the_travel_and_comes_back() -> None:
    z = 0.2
    a, b = _square(z), _square(z, x0=140.0)
    plan = LayerPlan(0, z, 0.2, (Travel(a[0]), Extrusion(Role.OUTER_WALL, a, 0.4, 0.2),
                                 Travel(b[0], retract=True, z_hop_mm=0.4), Extrusion(Role.OUTER_WALL, b, 0.4, 0.2)))
    text = write_gcode(Toolpaths((plan,)), GcodeSettings(), PROFILE).text
    lines = _layer_lines(text, 0)
    hop = lines.index("G0 Z0.600 F720")
    assert lines[hop - 1].startswith("G1 E-1.00000")  # retract before lifting
    assert lines[hop + 1].startswith("G0 X140.000 Y100.000")
    assert lines[hop + 2] == "G0 Z0.200 F720"
    assert lines[hop + 3].startswith("G1 E1.00000")


def test_first_layer_speed_and_role_speeds() -> None:
    settings = GcodeSettings(
        first_layer_speed_mm_s=20, outer_wall_speed_mm_s=30, inner_wall_speed_mm_s=40, infill_speed_mm_s=60,
        skin_speed_mm_s=45, travel_speed_mm_s=120, min_layer_time_s=0,
    )
    moves = read_gcode(write_gcode(_part(3), settings, PROFILE).text)
    roles = {name: i for i, name in enumerate(moves.roles)}
    extruding = moves.extruding
    assert set(moves.feedrate_mm_s[extruding & (moves.layer == 0)].round(6)) == {20.0}
    expected = {Role.OUTER_WALL: 30, Role.INNER_WALL: 40, Role.INFILL: 60, Role.SKIN: 45}
    for role, speed in expected.items():
        mask = extruding & (moves.layer == 1) & (moves.role == roles[role.value])
        assert mask.any() and np.allclose(moves.feedrate_mm_s[mask], speed)
    xy_travel = (moves.command == 0) & np.any(moves.start[:, :2] != moves.end[:, :2], axis=1)
    assert np.allclose(moves.feedrate_mm_s[xy_travel], 120)


def test_gap_fill_and_support_speeds() -> None:
    z = 0.4
    gap, sup = np.array([(100, 100, z), (110, 100, z)]), np.array([(100, 105, z), (110, 105, z)])
    first = LayerPlan(0, 0.2, 0.2, (Travel(_square(0.2)[0]), Extrusion(Role.SKIN, _square(0.2), 0.4, 0.2)))
    plan = LayerPlan(1, z, 0.2, (Travel(gap[0]), Extrusion(Role.GAP_FILL, gap, 0.4, 0.2),
                                 Travel(sup[0]), Extrusion(Role.SUPPORT, sup, 0.4, 0.2)))
    settings = GcodeSettings(inner_wall_speed_mm_s=33, print_speed_mm_s=44, min_layer_time_s=0)
    lines = _layer_lines(write_gcode(Toolpaths((first, plan)), settings, PROFILE).text, 1)
    assert lines[lines.index(";TYPE:GAP-FILL") + 1] == "G1 F1980"
    assert lines[lines.index(";TYPE:SUPPORT") + 1] == "G1 F2640"


def test_temperatures_switch_on_the_second_layer_and_fan_starts_on_its_layer() -> None:
    settings = GcodeSettings(
        first_layer_nozzle_temp_c=215, nozzle_temp_c=205, first_layer_bed_temp_c=65, bed_temp_c=60,
        fan_start_layer=3, fan_ratio=0.5,
    )
    program = write_gcode(_part(5), settings, PROFILE)
    start = program.text.split(";LAYER:0")[0]
    assert "M190 S65" in start and "M109 S215" in start  # the default start template heats and waits
    events = read_gcode(program.text).commands
    in_layers = [(layer, command) for layer, command in events if layer >= 0]
    assert (1, "M104 S205") in in_layers and (1, "M140 S60") in in_layers
    assert (0, "M107") in in_layers
    assert (2, "M106 S128") in in_layers
    fan_on = [layer for layer, command in in_layers if command.startswith("M106")]
    assert fan_on == [2]
    before_end = [c for layer, c in in_layers if layer < 4]  # the end template follows the last layer
    temperature_changes = [c for c in before_end if c.split()[0] in ("M104", "M109", "M140", "M190")]
    assert temperature_changes == ["M104 S205", "M140 S60"]


def test_same_temperatures_are_not_repeated_and_fan_from_the_first_layer() -> None:
    program = write_gcode(_part(3), GcodeSettings(fan_start_layer=1), PROFILE)
    events = [(layer, c) for layer, c in read_gcode(program.text).commands if 0 <= layer < 2]
    assert [c for _, c in events if c.startswith(("M104", "M140"))] == []
    assert (0, "M106 S255") in events


def test_start_and_end_templates_substitute_the_fixed_variables() -> None:
    start = " ".join(f"{name}={{{name}}}" for name in TEMPLATE_VARIABLES)
    profile = PrinterProfile(
        name="t", bed_x_mm=220, bed_y_mm=230, height_mm=240, nozzle_diameter_mm=0.6, filament_diameter_mm=2.85,
        start_gcode=f"; {start}\nM104 S{{first_layer_nozzle_temp_c}}\nM140 S{{first_layer_bed_temp_c}}\n",
        end_gcode="M104 S0\n; done {layer_count}\n",
    )
    settings = GcodeSettings(first_layer_nozzle_temp_c=212.5, nozzle_temp_c=205, first_layer_bed_temp_c=70)
    text = write_gcode(_part(4), settings, profile).text
    assert (
        "; first_layer_nozzle_temp_c=212.5 first_layer_bed_temp_c=70 nozzle_temp_c=205 bed_temp_c=60"
        " bed_x_mm=220 bed_y_mm=230 height_mm=240 layer_count=4 filament_diameter_mm=2.85 nozzle_diameter_mm=0.6"
    ) in text
    assert "\nM104 S212.5\nM140 S70\n" in text and "; done 4" in text
    assert "{" not in text.split(";LAYER_COUNT")[1]


def test_a_template_without_temperatures_gets_heat_and_wait_first() -> None:
    profile = PrinterProfile(name="t", start_gcode="G28\n")
    text = write_gcode(_part(1), GcodeSettings(first_layer_bed_temp_c=70), profile).text
    head = text.split(";LAYER:0")[0].splitlines()
    assert head.index("M190 S70") < head.index("M109 S210") < head.index("G28")


@pytest.mark.parametrize("field", ["start_gcode", "end_gcode"])
@pytest.mark.parametrize("placeholder", ["{bed_temperature}", "{first_layer_bed_temp_c + 5}"])
def test_an_unknown_template_variable_is_refused_before_any_work(field: str, placeholder: str) -> None:
    profile = PrinterProfile(name="t", **{field: f"M140 S{placeholder}\n"})
    calls: list[float] = []
    with pytest.raises(SettingsError) as caught:
        write_gcode(_part(2), GcodeSettings(), profile, progress=calls.append)
    message = str(caught.value)
    assert placeholder in message and field in message
    assert all(name in message for name in TEMPLATE_VARIABLES)
    assert calls == []


def test_header_comments_and_layers() -> None:
    toolpaths = _part(4)
    header = {"slice.layer_height_mm": 0.2, "path.wall_count": 2, "note": "two\nlines"}
    program = write_gcode(toolpaths, GcodeSettings(), PROFILE, header=header)
    lines = program.text.splitlines()
    assert lines[0] == f"; generated by Pentaslice {__version__}"
    [kinematics] = [line for line in lines if line.startswith("; pentaslice:kinematics ")]
    assert json.loads(kinematics.split(" ", 2)[2]) == {"type": "xyz"}
    assert "; slice.layer_height_mm = 0.2" in lines and "; path.wall_count = 2" in lines
    assert "; note = two lines" in lines
    assert ";LAYER_COUNT:4" in lines
    assert [line for line in lines if line.startswith(";LAYER:")] == [f";LAYER:{i}" for i in range(4)]
    assert ";Z:0.800" in lines
    types = [line for line in _layer_lines(program.text, 2) if line.startswith(";TYPE:")]
    assert types == [";TYPE:WALL-OUTER", ";TYPE:WALL-INNER", ";TYPE:FILL", ";TYPE:SKIN"]
    assert program.lines == program.text.count("\n") and program.text.endswith("\n")


def test_default_header_lists_the_gcode_settings() -> None:
    text = write_gcode(_part(1), GcodeSettings(retract_length_mm=0.8), PROFILE).text
    assert "; gcode.retract_length_mm = 0.8" in text and "; gcode.relative_e = True" in text


def test_footer_estimates_parse_back_and_with_gcode_stats(tmp_path: Path) -> None:
    program = write_gcode(_part(6), GcodeSettings(), PROFILE)
    est = program.estimate
    meta = read_gcode(program.text).metadata
    assert float(meta["print_time_s"]) == pytest.approx(est.print_time_s, abs=0.05)
    assert float(meta["filament used [mm]"]) == pytest.approx(est.filament_mm, abs=0.005)
    assert float(meta["filament used [g]"]) == pytest.approx(est.filament_g, abs=0.005)
    assert len(est.layer_times_s) == 6 and sum(est.layer_times_s) == pytest.approx(est.print_time_s)
    if not GCODE_STATS.exists():
        pytest.skip("shared/bench/peers/gcode_stats.py is not beside the repository")
    out = tmp_path / "part.gcode"
    out.write_text(program.text)
    stats = subprocess.run(
        [sys.executable, str(GCODE_STATS), "pentaslice", str(out), "/dev/null", "1", "1", "0", "0"],
        capture_output=True, text=True, check=True,
    )
    row = json.loads(stats.stdout)
    assert row["layers"] == 6 and row["layers_reported"] == 6
    assert row["est_print_s"] == pytest.approx(round(est.print_time_s), abs=1)
    assert row["filament_mm"] == pytest.approx(est.filament_mm, abs=0.01)
    assert row["filament_mm_parsed"] == pytest.approx(est.filament_mm, abs=0.1)


def test_estimate_matches_a_replan_of_the_written_moves() -> None:
    program = write_gcode(_part(5), GcodeSettings(), PROFILE)
    moves = read_gcode(program.text)
    n = len(moves.e)
    motion = Motion(moves.start, moves.end, moves.e, moves.feedrate_mm_s, np.zeros(n, dtype=np.int64),
                    np.full((n, 2), np.nan), moves.layer)
    times = move_times_s(motion, PROFILE.limits)
    inside = moves.layer >= 0
    per_layer = np.bincount(moves.layer[inside], weights=times[inside])
    # Layer 0 starts from wherever the start template left the nozzle and the last layer is followed by
    # the end template, neither of which the estimate times; the layers between must agree.
    assert per_layer[1:4] == pytest.approx(program.estimate.layer_times_s[1:4], rel=1e-6)


def test_short_layers_slow_down_to_the_minimum_layer_time() -> None:
    small = Toolpaths(tuple(
        LayerPlan(i, 0.2 * (i + 1), 0.2, (Travel(_square(0.2 * (i + 1), 5)[0]),
                                          Extrusion(Role.OUTER_WALL, _square(0.2 * (i + 1), 5), 0.4, 0.2)))
        for i in range(3)
    ))
    fast = write_gcode(small, GcodeSettings(min_layer_time_s=0), PROFILE)
    slow = write_gcode(small, GcodeSettings(min_layer_time_s=4, min_print_speed_mm_s=2), PROFILE)
    # 20 mm at 50 mm/s is 0.4 s: the layer is stretched to 4 s, so 5 mm/s (the travel is zero here).
    assert "G1 F300" in _layer_lines(slow.text, 1)
    assert slow.estimate.layer_times_s[1] == pytest.approx(4.0, rel=0.02)
    assert fast.estimate.layer_times_s[1] < 0.6
    floored = write_gcode(small, GcodeSettings(min_layer_time_s=4, min_print_speed_mm_s=10), PROFILE)
    assert "G1 F600" in _layer_lines(floored.text, 1)
    assert floored.estimate.layer_times_s[1] == pytest.approx(2.0, rel=0.05)


def test_a_toolpath_outside_the_bed_is_refused() -> None:
    line = np.array([(240.0, 100.0, 0.2), (255.0, 100.0, 0.2)])
    plan = LayerPlan(0, 0.2, 0.2, (Travel(line[0]), Extrusion(Role.SKIN, line, 0.4, 0.2)))
    with pytest.raises(MeshError, match=r"X reaches 255\.00 mm"):
        write_gcode(Toolpaths((plan,)), GcodeSettings(), PROFILE)
    tilted = Extrusion(Role.SKIN, line - [100, 0, 0], 0.4, 0.2, tool_axis=np.array([0.0, 0.6, 0.8]))
    with pytest.raises(MeshError, match="3-axis"):
        write_gcode(Toolpaths((LayerPlan(0, 0.2, 0.2, (tilted,)),)), GcodeSettings(), PROFILE)


def test_degenerate_input_writes_a_valid_program() -> None:
    z = 0.2
    dot = np.array([(100.0, 100.0, z), (100.0, 100.0, z)])
    plans = (LayerPlan(0, z, 0.2, (Extrusion(Role.SKIN, dot, 0.4, 0.2),)), LayerPlan(1, 0.4, 0.2, ()))
    program = write_gcode(Toolpaths(plans), GcodeSettings(), PROFILE)
    assert program.estimate.filament_mm == 0.0 and program.estimate.layer_times_s == (0.0, 0.0)
    assert ";LAYER:1" in program.text
    empty = write_gcode(Toolpaths(()), GcodeSettings(), PROFILE)
    assert empty.estimate.print_time_s == 0.0 and ";LAYER_COUNT:0" in empty.text


def test_progress_rises_to_one() -> None:
    seen: list[float] = []
    write_gcode(_part(5), GcodeSettings(), PROFILE, progress=seen.append)
    assert seen == sorted(seen) and seen[-1] == 1.0 and len(seen) == 6


def _benchy_sized(layers: int = 240) -> Toolpaths:
    """~200k extrusion points in ~17k paths over 240 layers, like 3DBenchy at the bench settings."""
    plans = []
    for i in range(layers):
        z = round(0.2 * (i + 1), 6)
        moves: list[Travel | Extrusion] = []
        for k in range(4):
            t = 0.01 * i + np.linspace(0, 2 * np.pi, 151)
            r = 20 - 0.4 * k
            ring = np.column_stack([125 + r * np.cos(t), 125 + r * np.sin(t), np.full(151, z)])
            role = Role.OUTER_WALL if k == 0 else Role.INNER_WALL
            moves += [Travel(ring[0], retract=True), Extrusion(role, ring, 0.4, 0.2)]
        ys = np.repeat(np.linspace(112, 138, 100), 2)
        xs = np.tile([112.0, 138.0, 138.0, 112.0], 50)
        moves += [Travel(np.array([xs[0], ys[0], z]), retract=True),
                  Extrusion(Role.INFILL, np.column_stack([xs, ys, np.full(200, z)]), 0.4, 0.2)]
        for j in range(60):
            seg = np.array([(100.0 + 0.5 * j, 100.0, z), (100.0 + 0.5 * j, 104.0, z), (100.2 + 0.5 * j, 104.0, z)])
            moves += [Travel(seg[0], retract=j % 4 == 0), Extrusion(Role.SKIN, seg, 0.4, 0.2)]
        plans.append(LayerPlan(i, z, 0.2, tuple(moves)))
    return Toolpaths(tuple(plans))


@pytest.mark.parametrize("arcs", [False, True])
def test_benchy_sized_toolpaths_are_written_quickly_and_completely(arcs: bool) -> None:
    toolpaths = _benchy_sized()
    points = sum(len(m.points) for p in toolpaths.layers for m in p.moves if isinstance(m, Extrusion))
    assert points > 190_000
    began = time.perf_counter()
    program = write_gcode(toolpaths, GcodeSettings(arc_fitting=arcs), PROFILE)
    elapsed = time.perf_counter() - began
    assert elapsed < 3.0  # about 0.4 s on the 2-core dev machine; generous for a loaded CI
    moves = read_gcode(program.text)
    assert moves.layer_count == 240 and int(moves.layer.max()) == 239
    assert moves.extruded_mm == pytest.approx(_expected_filament(toolpaths), rel=1e-5)
    assert program.estimate.filament_mm == pytest.approx(_expected_filament(toolpaths), rel=1e-9)
