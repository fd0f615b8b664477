"""`pentaslice orient` as users run it: a real process, ranked candidates, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import trimesh

PENTASLICE = [sys.executable, "-m", "pentaslice.cli"]


def run(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*PENTASLICE, *map(str, args)], capture_output=True, text=True, timeout=120)


@pytest.fixture
def t_stl(tmp_path: Path) -> Path:
    stem = trimesh.creation.box((10, 10, 20))
    stem.apply_translation((0, 0, 10))
    bar = trimesh.creation.box((30, 10, 5))
    bar.apply_translation((0, 0, 22.5))
    path = tmp_path / "t.stl"
    trimesh.util.concatenate([stem, bar]).export(path)  # overlapping bodies: the load stage copes
    return path


def test_orient_json_ranks_candidates_best_first(t_stl: Path) -> None:
    result = run("orient", t_stl, "--json", "--directions", "42", "--top", "0")
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    scores = [c["score"] for c in data["candidates"] if c["stability_ratio"] > 0]
    assert scores == sorted(scores) and data["candidates"][0] == data["best"]
    assert data["best"]["support_volume_mm3"] < data["input"]["support_volume_mm3"]
    assert set(data["input"]) >= {"support_contact_mm2", "build_time_s", "surface_error_mm2", "strength_penalty"}


def test_orient_table_and_weights(t_stl: Path) -> None:
    result = run("orient", t_stl, "--weights", "height=1,support=0.1", "--set", "orient.refine=false", "--top", "3")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert lines[0].split()[:3] == ["rank", "direction", "score"] and lines[1].split()[0] == "input"
    assert len(lines) == 5


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--weights", "supprt=1"], "unknown objective supprt"),
        (["--weights", "support"], "--weights expects"),
        (["--set", "support.overhang_angle_deg=95"], "overhang_angle_deg"),
        (["--preset", "strongest"], "load_direction"),
    ],
)
def test_orient_bad_input_is_one_line(t_stl: Path, args: list[str], message: str) -> None:
    result = run("orient", t_stl, *args)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in result.stderr


def test_orient_missing_file(tmp_path: Path) -> None:
    result = run("orient", tmp_path / "nope.stl")
    assert result.returncode == 2 and "no such file" in result.stderr
