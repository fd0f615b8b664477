"""Stage values survive the trip through bytes, and stages run from artifacts give the CLI's G-code."""

from __future__ import annotations

import io

import numpy as np
import pytest
import trimesh

from pentaslice import artifacts
from pentaslice.pipeline import Job, report_from_artifacts, run_stage, slice_model, stages_for
from pentaslice.stages.load import ModelSource
from pentaslice_contracts import InputError, Settings, SettingsError, load_profile


def tube_with_box() -> bytes:
    tube = trimesh.creation.annulus(r_min=3.0, r_max=6.0, height=2.0, sections=32)
    bar = trimesh.creation.box((4, 20, 1.0))
    bar.apply_translation([20, 0, 0.5])
    return bytes(trimesh.util.concatenate([tube, bar]).export(file_type="stl"))


SETTINGS = Settings()
PROFILE = load_profile("generic-3axis")


def test_round_trip_keeps_every_value() -> None:
    result = slice_model([ModelSource("part.stl", tube_with_box())], SETTINGS, PROFILE)
    model = artifacts.decode_model(artifacts.encode_model(result.model))
    assert np.array_equal(model.mesh.vertices, result.model.mesh.vertices)
    assert model.parts == result.model.parts and model.repairs == result.model.repairs
    stack = artifacts.decode_layers(artifacts.encode_layers(result.stack))
    assert all(
        len(a.area.islands) == len(b.area.islands)
        and all(np.array_equal(la.points, lb.points) for la, lb in zip(a.area.loops(), b.area.loops(), strict=True))
        and (a.z_mm, a.height_mm) == (b.z_mm, b.height_mm)
        for a, b in zip(stack.layers, result.stack.layers, strict=True)
    )
    assert any(island.holes for layer in stack.layers for island in layer.area.islands)
    paths = artifacts.decode_toolpaths(artifacts.encode_toolpaths(result.toolpaths))
    for a, b in zip(paths.layers, result.toolpaths.layers, strict=True):
        assert len(a.moves) == len(b.moves)
        for ma, mb in zip(a.moves, b.moves, strict=True):
            assert type(ma) is type(mb)
            if hasattr(ma, "points"):
                assert ma.role == mb.role and np.array_equal(ma.points, mb.points)
            else:
                assert ma.retract == mb.retract and np.array_equal(ma.to, mb.to)


def test_stages_from_artifacts_give_the_same_gcode() -> None:
    source = tube_with_box()
    direct = slice_model([ModelSource("part.stl", source)], SETTINGS, PROFILE)
    job = Job(SETTINGS, PROFILE)
    store: dict[str, bytes] = {"sources": source}
    for stage in stages_for("planar"):
        store.update(run_stage(stage, job, {k: store[k] for k in stage.inputs}, "part.stl"))
    assert store["gcode"].decode() == direct.gcode.text
    report = report_from_artifacts("planar", store, direct.report["stage_seconds"])
    assert report == direct.report


def test_damaged_or_wrong_artifacts_are_refused() -> None:
    with pytest.raises(InputError, match="damaged"):
        artifacts.decode_layers(b"not an npz")
    model = artifacts.encode_model(slice_model([ModelSource("p.stl", tube_with_box())], SETTINGS, PROFILE).model)
    with pytest.raises(InputError, match="expected a layers artifact"):
        artifacts.decode_layers(model)
    buffer = io.BytesIO()
    np.savez(buffer, meta=np.array([object()], dtype=object))
    with pytest.raises(InputError):
        artifacts.decode_model(buffer.getvalue())  # pickled content is never loaded


def test_unknown_mode_is_a_settings_error() -> None:
    with pytest.raises(SettingsError, match="available modes: planar, five-axis"):
        stages_for("four-axis")


def test_contracts_know_the_pipeline_stage_order() -> None:
    from pentaslice.pipeline import MODES
    from pentaslice_contracts.jobs import STAGES_BY_MODE

    assert {mode: tuple(s.name for s in stages) for mode, stages in MODES.items()} == STAGES_BY_MODE
