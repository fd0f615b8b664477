"""The orient mode (the upload page's orientation preview): the planar job's ingest and orient stages
only, and a report whose rotate_deg, fed back with orient.mode none, places the part exactly as the
automatic planar job does."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from pentaslice import artifacts, report
from pentaslice.pipeline import Job, Stage, report_from_artifacts, run_stage, slice_model, stages_for
from pentaslice.stages.load import ModelSource
from pentaslice_contracts import Settings, apply_overrides, load_profile

PLACED_TOLERANCE_MM = 1e-6


def run_chain(stages: Sequence[Stage], overrides: Mapping[str, Any], data: bytes, name: str) -> dict[str, bytes]:
    """The stages one at a time on stored artifacts, as the worker runs them."""
    job = Job(apply_overrides(Settings(), dict(overrides)), load_profile("generic-3axis"))
    stored: dict[str, bytes] = {"sources": data}
    for stage in stages:
        stored.update(run_stage(stage, job, stored, name))
    return stored


def turned_stl(path: Path, turn_deg: tuple[float, float, float]) -> bytes:
    """The model at ``path`` turned about X, then Y, then Z, as binary STL (a file in no good orientation)."""
    mesh = trimesh.load(path, force="mesh")
    mesh.apply_transform(trimesh.transformations.compose_matrix(angles=np.radians(turn_deg)))
    assert np.allclose(mesh.vertices, trimesh.load(path, force="mesh").vertices @ _matrix(turn_deg).T)
    data: bytes = mesh.export(file_type="stl")
    return data


def _matrix(turn_deg: tuple[float, float, float]) -> Any:
    return Rotation.from_euler("xyz", turn_deg, degrees=True).as_matrix()


def placing(mode: str) -> list[Stage]:
    return [s for s in stages_for(mode) if s.name in ("ingest", "orient")]


def test_orient_mode_is_the_planar_ingest_and_orient() -> None:
    assert stages_for("orient") == tuple(placing("planar"))


@pytest.mark.slow
@pytest.mark.parametrize(
    ("model", "preset"),
    [("featuretype.stl", "min-support"), ("pi_3mm.stl", "min-support"), ("featuretype.stl", "best-surface")],
)
@pytest.mark.parametrize("file_turn", [None, (20.0, -35.0, 50.0)], ids=["as-given", "turned"])
def test_the_chosen_turn_fed_back_places_the_part_as_the_automatic_job(
    models_dir: Path, model: str, preset: str, file_turn: tuple[float, float, float] | None
) -> None:
    data = (models_dir / model).read_bytes() if file_turn is None else turned_stl(models_dir / model, file_turn)
    chosen = {"orient.preset": preset}
    preview = run_chain(stages_for("orient"), chosen, data, model)
    assert {"parts", "model", "orientation", "preview_mesh"} <= set(preview)
    assert not {"gcode", "layers", "toolpaths"} & set(preview), "an orient job slices nothing"
    built = report_from_artifacts("orient", preview, {"ingest": 0.1, "orient": 1.0})
    assert built["mode"] == "orient" and built["stage_seconds"] == {"ingest": 0.1, "orient": 1.0}
    (entry,) = built["orientation"]
    assert entry["mode"] == "auto" and entry["preset"] == preset and entry["candidates"] > 100
    for scores in (entry["chosen"], entry["input"]):
        assert {"support_volume_mm3", "support_contact_mm2", "build_height_mm", "build_time_s"} <= set(scores)
    assert built["rotate_deg"] == entry["rotate_deg"]
    # the stage's own angles are the same turn, rounded to 1e-4 degree
    assert np.allclose(entry["rotate_deg"], entry["rotation_deg"], rtol=0.0, atol=5.1e-5)

    automatic = run_chain(placing("planar"), chosen, data, model)
    fixed = run_chain(
        placing("planar"), {"orient.mode": "none", "orient.rotate_deg": built["rotate_deg"]}, data, model
    )
    auto_model, fixed_model = artifacts.decode_model(automatic["model"]), artifacts.decode_model(fixed["model"])
    assert np.array_equal(auto_model.mesh.vertices, artifacts.decode_model(preview["model"]).mesh.vertices)
    assert np.array_equal(auto_model.mesh.faces, fixed_model.mesh.faces)
    gap = float(np.abs(auto_model.mesh.vertices - fixed_model.mesh.vertices).max())
    assert gap <= PLACED_TOLERANCE_MM, f"the previewed turn moves a vertex by {gap:.3g} mm"
    assert automatic["preview_mesh"] == preview["preview_mesh"], "model.stl shows what slicing places"
    print(f"{model} {preset}: turn {built['rotate_deg']}, placement reproduced to {gap:.2g} mm")


def test_slicing_in_the_previewed_turn_prints_what_the_preset_prints(models_dir: Path) -> None:
    data = (models_dir / "pi_3mm.stl").read_bytes()
    preview = run_chain(stages_for("orient"), {}, data, "pi_3mm.stl")
    turn = report_from_artifacts("orient", preview, {})["rotate_deg"]
    profile = load_profile("generic-3axis")
    automatic = slice_model([ModelSource("pi_3mm.stl", data)], Settings(), profile)
    fixed_settings = apply_overrides(Settings(), {"orient.mode": "none", "orient.rotate_deg": turn})
    fixed = slice_model([ModelSource("pi_3mm.stl", data)], fixed_settings, profile)
    assert np.abs(automatic.model.mesh.vertices - fixed.model.mesh.vertices).max() <= PLACED_TOLERANCE_MM
    for figure in ("layers", "print_time_s", "filament_mm", "support_volume_mm3"):
        assert fixed.report[figure] == automatic.report[figure], figure
    assert fixed.report["orientation"][0]["mode"] == "rotate"


def test_one_rotate_deg_only_when_every_part_turned_alike(models_dir: Path) -> None:
    pi = (models_dir / "pi_3mm.stl").read_bytes()
    feature = (models_dir / "featuretype.stl").read_bytes()
    job = Job(Settings(), load_profile("generic-3axis"))
    ingest, orient = stages_for("orient")

    def orient_report(sources: list[ModelSource]) -> dict[str, Any]:
        values: dict[str, Any] = dict(ingest.run(job, {"sources": sources}, None))
        values.update(orient.run(job, values, None))
        return report.orient_report(values, {})

    twins = orient_report([ModelSource("a.stl", pi), ModelSource("b.stl", pi)])
    assert twins["rotate_deg"] is not None and len(twins["orientation"]) == 2
    assert twins["orientation"][0]["rotate_deg"] == twins["orientation"][1]["rotate_deg"]
    mixed = orient_report([ModelSource("pi.stl", pi), ModelSource("feature.stl", feature)])
    assert mixed["rotate_deg"] is None, "one setting cannot turn two parts differently"
    assert [len(o["rotate_deg"]) for o in mixed["orientation"]] == [3, 3]
