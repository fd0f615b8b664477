"""The `pentaslice` command as users run it: a real process, real files, exit codes and messages."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import trimesh

PENTASLICE = [sys.executable, "-m", "pentaslice.cli"]


def run(*args: str | Path, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*PENTASLICE, *map(str, args)], capture_output=True, text=True, timeout=120, cwd=cwd)


@pytest.fixture
def cube_stl(tmp_path: Path) -> Path:
    path = tmp_path / "cube.stl"
    trimesh.creation.box((20, 20, 10)).export(path)
    return path


def one_line_error(result: subprocess.CompletedProcess[str]) -> str:
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    return lines[0]


def test_slice_writes_gcode_and_report(cube_stl: Path, tmp_path: Path) -> None:
    out, report = tmp_path / "cube.gcode", tmp_path / "report.json"
    result = run("slice", cube_stl, "-o", out, "--preset", "bench-baseline", "--report", report)
    assert result.returncode == 0, result.stderr
    data = json.loads(report.read_text())
    assert data["layers"] == 50
    assert data["print_time_s"] > 60 and data["filament_mm"] > 100 and data["filament_g"] > 0
    assert set(data["stage_seconds"]) == {"ingest", "orient", "support", "slice", "path", "gcode"}
    assert isinstance(data["warnings"], list)
    text = out.read_text()
    assert "; pentaslice:kinematics {\"type\": \"xyz\"}" in text
    assert text.count(";LAYER:") == 50
    assert not list(tmp_path.glob(".*.part")), "temporary files left behind"


def test_set_overrides_and_scale(cube_stl: Path, tmp_path: Path) -> None:
    report = tmp_path / "r.json"
    result = run("slice", cube_stl, "-o", tmp_path / "c.gcode", "--set", "slice.layer_height_mm=0.1",
                 "--set", "first_layer_height_mm=0.1", "--scale", "2", "--report", report, "--quiet")
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    assert json.loads(report.read_text())["layers"] == 200


def test_several_inputs_are_placed_side_by_side(cube_stl: Path, tmp_path: Path) -> None:
    report = tmp_path / "r.json"
    result = run("slice", cube_stl, cube_stl, "-o", tmp_path / "two.gcode", "--report", report, "-q")
    assert result.returncode == 0, result.stderr
    parts = json.loads(report.read_text())["parts"]
    assert len(parts) == 2
    assert abs(parts[0]["offset_mm"][0] - parts[1]["offset_mm"][0]) >= 20


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--set", "slice.layer_heigth_mm=0.1"], "did you mean"),
        (["--set", "slice.layer_height_mm=7"], "allowed"),
        (["--set", "path.infill_pattern=honeycomb"], "infill_pattern"),
        (["--set", "nonsense"], "KEY=VALUE"),
        (["--printer", "no-such-printer"], "unknown printer"),
        (["--preset", "no-such-preset"], "unknown preset"),
        (["--scale", "20"], "build volume"),
    ],
)
def test_bad_settings_exit_2_with_one_line(cube_stl: Path, tmp_path: Path, args: list[str], expected: str) -> None:
    out = tmp_path / "x.gcode"
    line = one_line_error(run("slice", cube_stl, "-o", out, *args))
    assert expected in line
    assert not out.exists(), "no output is written for bad input"


def test_bad_files_exit_2_with_one_line(tmp_path: Path) -> None:
    missing = one_line_error(run("slice", tmp_path / "nope.stl", "-o", tmp_path / "o.gcode"))
    assert "no such file" in missing
    png = tmp_path / "picture.stl"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 100)
    assert "not a supported" in one_line_error(run("slice", png, "-o", tmp_path / "o.gcode"))
    truncated = tmp_path / "cut.stl"
    truncated.write_bytes(b"\0" * 80 + struct.pack("<I", 1000) + b"\0" * 500)
    assert "truncated" in one_line_error(run("slice", truncated, "-o", tmp_path / "o.gcode"))
    empty = tmp_path / "empty.stl"
    empty.write_bytes(b"")
    one_line_error(run("slice", empty, "-o", tmp_path / "o.gcode"))
    flat = tmp_path / "flat.stl"
    trimesh.Trimesh([[0, 0, 0], [10, 0, 0], [0, 10, 0]], [[0, 1, 2]]).export(flat)
    one_line_error(run("slice", flat, "-o", tmp_path / "o.gcode"))
    nan = tmp_path / "nan.stl"
    mesh = trimesh.creation.box((5, 5, 5))
    vertices = np.array(mesh.vertices)
    vertices[0, 0] = np.nan
    trimesh.Trimesh(vertices, mesh.faces, process=False).export(nan)
    assert "finite" in one_line_error(run("slice", nan, "-o", tmp_path / "o.gcode"))
    assert not (tmp_path / "o.gcode").exists()


def test_usage_errors_are_one_line(cube_stl: Path) -> None:
    one_line_error(run("slice", cube_stl))  # no -o
    one_line_error(run("frobnicate"))


def test_profiles_and_settings_listing() -> None:
    profiles = run("profiles")
    assert profiles.returncode == 0
    assert "generic-3axis" in profiles.stdout and "250 x 250 x 250" in profiles.stdout
    assert "generic-3axis" in json.loads(run("profiles", "--json").stdout)
    schema = json.loads(run("settings", "--schema").stdout)
    assert {"load", "slice", "path", "gcode"} <= set(schema["properties"])
    listing = run("settings").stdout
    assert "slice.layer_height_mm" in listing and "path.infill_pattern" in listing


def test_layer_exports(cube_stl: Path, tmp_path: Path) -> None:
    svg, cli, png = tmp_path / "l.svg", tmp_path / "l.cli", tmp_path / "l.zip"
    assert run("layers", cube_stl, "--format", "svg", "-o", svg, "-q").returncode == 0
    assert svg.read_text().count('id="layer-') == 50
    assert run("layers", cube_stl, "--format", "cli", "-o", cli, "-q").returncode == 0
    text = cli.read_text()
    assert text.count("$$LAYER/") == 50 and "$$HATCHES/" in text and "$$LABEL/1,cube" in text
    assert run("layers", cube_stl, "--format", "png", "--pixel-mm", "0.5", "-o", png, "-q").returncode == 0
    with zipfile.ZipFile(png) as z:
        assert len([n for n in z.namelist() if n.endswith(".png")]) == 50
    assert "pixel" in one_line_error(run("layers", cube_stl, "--format", "png", "--pixel-mm", "0", "-o", png))
