"""The browser preview's data through the API and a real worker: preview.json, model.stl, G-code layers by Range."""

from __future__ import annotations

import io
import struct
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from apikit import RunningApi, box_stl

TIMEOUT_S = 120.0


def _stl_attributes(data: bytes) -> np.ndarray:
    count = struct.unpack("<I", data[80:84])[0]
    assert len(data) == 84 + 50 * count
    loaded = trimesh.load(io.BytesIO(data), file_type="stl", process=False)
    assert len(loaded.faces) == count
    return np.asarray(loaded.face_attributes["stl"])


def _check_layers_by_range(api: RunningApi, done: dict[str, Any], user: dict[str, str]) -> dict[str, Any]:
    """preview.json's byte spans fetched from the G-code with Range requests are exactly those layers."""
    answer = api.client.get(done["artifacts"]["preview.json"], headers=user)
    assert answer.status_code == 200 and answer.headers["content-type"] == "application/json"
    index: dict[str, Any] = answer.json()
    gcode = api.client.get(done["artifacts"]["gcode"], headers=user).content
    assert index["gcode_bytes"] == len(gcode) and len(index["layers"]) == done["report"]["layers"]
    picked = index["layers"][:: max(1, len(index["layers"]) // 4)] + index["layers"][-1:]
    for layer in picked:
        wanted = {**user, "Range": f"bytes={layer['start']}-{layer['end'] - 1}"}
        part = api.client.get(done["artifacts"]["gcode"], headers=wanted)
        assert part.status_code == 206, part.text
        assert part.content == gcode[layer["start"] : layer["end"]]
        assert part.content.startswith(f";LAYER:{layer['index']}\n".encode())
    return index


def test_a_finished_job_offers_its_preview_and_model(api: RunningApi, worker_process: Any, models_dir: Path) -> None:
    worker_process(concurrency=2)
    user = api.user()
    planar_settings = '{"slice": {"layer_height_mm": 0.25, "first_layer_height_mm": 0.25}}'
    planar = api.upload(box_stl((20, 15, 5)), user, "block.stl", settings=planar_settings).json()
    fields = {"mode": "five-axis", "printer": "five-axis-ac", "settings": '{"fiveaxis": {"baseline": false}}'}
    branched = api.upload((models_dir / "y_shape.stl").read_bytes(), user, "y_shape.stl", **fields).json()

    done = api.wait_finished(planar["id"], user, TIMEOUT_S)
    assert done["status"] == "succeeded", done
    assert {"preview.json", "model.stl"} <= set(done["artifacts"])
    index = _check_layers_by_range(api, done, user)
    assert index["mode"] == "planar" and index["kinematics"] == {"kind": "xyz"} and len(index["layers"]) == 20
    size = np.subtract(*index["bounds_mm"][::-1])
    np.testing.assert_allclose(size, [19.6, 14.6, 4.75], atol=0.01)  # wall centres; tops of 0.25 mm layers
    named = api.client.get(done["artifacts"]["preview.json"], headers=user).headers["content-disposition"]
    assert 'filename="block.preview.json"' in named
    model = api.client.get(done["artifacts"]["model.stl"], headers=user)
    assert model.status_code == 200 and model.headers["content-type"] == "model/stl"
    assert 'filename="block.model.stl"' in model.headers["content-disposition"]
    attributes = _stl_attributes(model.content)
    assert len(attributes) == 12 and not attributes.any()
    head = api.client.get(done["artifacts"]["model.stl"], headers={**user, "Range": "bytes=80-83"})
    assert head.status_code == 206 and struct.unpack("<I", head.content) == (12,)

    done = api.wait_finished(branched["id"], user, TIMEOUT_S)
    assert done["status"] == "succeeded", done
    index = _check_layers_by_range(api, done, user)
    assert index["mode"] == "five-axis" and index["kinematics"]["kind"] == "xyzac-trt"
    report_components = done["report"]["components"]
    assert [c["index"] for c in index["components"]] == [c["index"] for c in report_components]
    assert [c["a_deg"] for c in index["components"]] == [c["a_deg"] for c in report_components]
    attributes = _stl_attributes(api.client.get(done["artifacts"]["model.stl"], headers=user).content)
    assert set(attributes.tolist()) == {c["index"] + 1 for c in report_components}
