"""Dialects: each firmware's output parses to the same print and differs only in its own words."""

from __future__ import annotations

import numpy as np
import pytest

from pentaslice.dialects import DIALECTS, Klipper, Marlin, RepRapFirmware, dialect_for
from pentaslice.gcode_reader import read_gcode
from pentaslice.stages.gcode import write_gcode
from pentaslice.toolpaths import Extrusion, LayerPlan, Role, Toolpaths, Travel
from pentaslice_contracts.errors import SettingsError
from pentaslice_contracts.profiles import PrinterProfile, builtin_profiles
from pentaslice_contracts.settings import GcodeSettings


def _rings(layers: int = 3) -> Toolpaths:
    plans = []
    for i in range(layers):
        z = 0.2 * (i + 1)
        t = np.linspace(0, 2 * np.pi, 61)
        ring = np.column_stack([100 + 10 * np.cos(t), 100 + 10 * np.sin(t), np.full(61, z)])
        line = np.array([(95.0, 100.0, z), (105.0, 100.0, z)])
        moves = (Travel(ring[0], retract=True), Extrusion(Role.OUTER_WALL, ring, 0.4, 0.2),
                 Travel(line[0], retract=True), Extrusion(Role.INFILL, line, 0.4, 0.2))
        plans.append(LayerPlan(i, z, 0.2, moves))
    return Toolpaths(tuple(plans))


def _program(dialect: str, **settings: object) -> str:
    profile = PrinterProfile(name=f"test-{dialect}", dialect=dialect)
    gcode = GcodeSettings(fan_ratio=0.5, nozzle_temp_c=200, **settings)
    return write_gcode(_rings(), gcode, profile).text


def test_lookup_by_name() -> None:
    assert isinstance(dialect_for("marlin"), Marlin)
    assert isinstance(dialect_for("reprapfirmware"), RepRapFirmware)
    assert isinstance(dialect_for("klipper"), Klipper)
    with pytest.raises(SettingsError, match="known: marlin, reprapfirmware, klipper"):
        dialect_for("smoothie")


@pytest.mark.parametrize("name", list(DIALECTS))
@pytest.mark.parametrize("arcs", [False, True])
def test_every_dialect_writes_the_same_print(name: str, arcs: bool) -> None:
    reference = read_gcode(_program("marlin", arc_fitting=arcs))
    moves = read_gcode(_program(name, arc_fitting=arcs))
    assert moves.layer_count == reference.layer_count == 3
    assert moves.extruded_mm == pytest.approx(reference.extruded_mm, abs=1e-6)
    assert np.allclose(moves.layer_bounds(), reference.layer_bounds())
    text = _program(name)
    assert f"; gcode_flavor = {name}" in text


def test_marlin_words() -> None:
    text = _program("marlin")
    assert "\nM106 S128\n" in text and "\nM107\n" in text
    assert "\nM104 S200\n" in text
    assert "SET_PRINT_STATS_INFO" not in text and "\nT0" not in text


def test_reprapfirmware_selects_the_tool_and_writes_fan_ratios() -> None:
    text = _program("reprapfirmware")
    assert "\nT0 ; select the tool\n" in text
    assert "\nM106 P0 S0.50\n" in text and "\nM106 P0 S0.00\n" in text
    assert "\nM104 T0 S200\n" in text
    assert "M107" not in text.split(";LAYER:0")[1].split(";LAYER:2")[0]


def test_klipper_reports_layers_to_its_front_ends() -> None:
    text = _program("klipper")
    assert "\nSET_PRINT_STATS_INFO TOTAL_LAYER=3\n" in text
    for layer in range(3):
        assert f";LAYER:{layer}\n" in text
        assert f"\nSET_PRINT_STATS_INFO CURRENT_LAYER={layer + 1}\n" in text
    assert "\nM106 S128\n" in text


def test_klipper_profile_macro_gets_the_temperatures() -> None:
    profile = builtin_profiles()["generic-klipper"]
    text = write_gcode(_rings(), GcodeSettings(first_layer_bed_temp_c=65), profile).text
    assert "PRINT_START BED=65 EXTRUDER=210" in text
    head = text.split(";LAYER:0")[0]
    assert "M109" not in head and "M190" not in head  # the macro heats; nothing is added before it


def test_dialect_words_for_tools_and_fan_extremes() -> None:
    marlin, rrf = Marlin(), RepRapFirmware()
    assert marlin.set_temperature(1, 212.5, wait=True) == "M109 T1 S212.5"
    assert marlin.set_bed_temperature(60, wait=False) == "M140 S60"
    assert marlin.fan(1.0) == "M106 S255" and marlin.fan(0.0) == "M107"
    assert rrf.fan(1.0) == "M106 P0 S1.00"
    assert rrf.set_temperature(0, 215, wait=True) == "M109 T0 S215"
