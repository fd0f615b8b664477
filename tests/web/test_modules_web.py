"""The page's pure modules, run in Chromium as the page loads them (ES modules served by the API):
the G-code parser against the core's table kinematics, arcs, E modes and byte-range starts; the
event-stream parser; the STL reader. No worker: only the API serving the files."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from webkit import Stack, running_stack

from pentaslice.kinematics import TableAC

# Axis points off the table centre and a reversed A, so a wrong sign or offset cannot pass.
KINEMATICS = {"type": "xyzac-trt", "a_axis_point": [95.0, 80.0, -20.0], "c_axis_point": [110.0, 104.0, 0.0],
              "a_sign": -1, "c_sign": 1}  # fmt: skip


@pytest.fixture(scope="module")
def api_only(redis_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    with running_stack(redis_url, tmp_path_factory.mktemp("web-modules"), worker=False) as stack:
        yield stack


@pytest.fixture
def module_page(api_only: Stack, watched: Any) -> Any:
    page = watched.page
    page.goto(api_only.url)  # the sign-in page: the origin the modules load from
    return page


def run(page: Any, module: str, body: str, arg: Any) -> Any:
    """Import /web/js/<module> in the page and evaluate ``body`` (a function of (m, arg))."""
    script = f"async (arg) => {{ const m = await import('/web/js/{module}'); return ({body})(m, arg); }}"
    return page.evaluate(script, arg)


def test_five_axis_moves_come_back_to_part_coordinates(module_page: Any) -> None:
    table = TableAC.from_description(KINEMATICS)
    rng = np.random.default_rng(7)
    part = rng.uniform([-30, -30, 0], [30, 30, 40], size=(40, 3)) + np.array([110.0, 104.0, 0.0])
    poses = [(0.0, 0.0), (-45.0, -89.25), (30.5, 200.0)]
    lines = [f"; pentaslice:kinematics {json.dumps(KINEMATICS)}", "M83", ";LAYER_COUNT:3"]
    for layer, (a, c) in enumerate(poses):
        machine = table.to_machine(part, a, c)
        lines += [f";LAYER:{layer}", ";Z:0.2", ";HEIGHT:0.2", f";COMPONENT:{layer} A={a:.3f} C={c:.3f}",
                  f"G0 A{a:.4f} C{c:.4f} F7200", ";TYPE:WALL-OUTER"]  # fmt: skip
        lines.append(f"G0 X{machine[0, 0]:.5f} Y{machine[0, 1]:.5f} Z{machine[0, 2]:.5f}")
        lines += [f"G1 X{x:.5f} Y{y:.5f} Z{z:.5f} E0.1" for x, y, z in machine[1:]]
    got = run(
        module_page, "gcode-parse.js",
        """(m, text) => {
            const header = m.readHeader(text);
            const {layers} = m.parseLayers(text, {relativeE: header.relativeE, kinematics: header.kinematics});
            return layers.map(l => ({index: l.index, component: l.component, a: l.aDeg, c: l.cDeg,
                                     ends: Array.from(l.extrude).filter((_, i) => i % 6 >= 3)}));
        }""",
        "\n".join(lines) + "\n",
    )  # fmt: skip
    assert [(g["index"], g["component"]) for g in got] == [(0, 0), (1, 1), (2, 2)]
    for layer, (a, c) in zip(got, poses, strict=True):
        assert (layer["a"], layer["c"]) == pytest.approx((a, c), abs=1e-3)
        ends = np.asarray(layer["ends"]).reshape(-1, 3)
        np.testing.assert_allclose(ends, part[1:], atol=2e-3)  # float32 buffers, 5 decimals in the file


def test_arcs_absolute_e_and_a_range_from_mid_file(module_page: Any) -> None:
    text = "\n".join([
        ";LAYER:7", ";Z:1.4", "M82", "G92 E10",
        "G1 X20 Y10 Z1.4 E10",          # the position was unknown: nothing drawn; no E increase either
        ";TYPE:SKIN",
        "G3 X10 Y20 I-10 J0 E11",       # counter-clockwise quarter about (10, 10), through x, y >= 10
        "G2 X0 Y30 I0 J10 E12",         # clockwise quarter about (10, 30), through x <= 10, y <= 30
        "G1 X0 Y0 E11.5",               # E goes back: a travel, not an extrusion
        "G1 X5 Y0 E12.5",
        ";LAYER:8", ";Z:1.6", "G1 X5 Y5 Z1.6 E13",
    ]) + "\n"  # fmt: skip
    got = run(
        module_page, "gcode-parse.js",
        """(m, text) => {
            const {layers, roles} = m.parseLayers(text, {relativeE: true});
            return layers.map(l => ({index: l.index, z: l.zMm, extrude: Array.from(l.extrude),
                                     travel: Array.from(l.travel), roles: Array.from(l.roles).map(r => roles[r])}));
        }""",
        text,
    )  # fmt: skip
    seven, eight = got
    assert seven["index"] == 7 and seven["z"] == pytest.approx(1.4)
    segments = np.asarray(seven["extrude"]).reshape(-1, 6)
    pieces = (len(segments) - 1) // 2
    assert pieces >= math.ceil((math.pi / 2) * 10 / 0.5), "each quarter in pieces of at most 0.5 mm"
    ccw, cw = segments[:pieces], segments[pieces:-1]
    for arc, centre in ((ccw, (10, 10)), (cw, (10, 30))):
        points = arc[:, 3:5]
        np.testing.assert_allclose(np.hypot(points[:, 0] - centre[0], points[:, 1] - centre[1]), 10, atol=1e-4)
        np.testing.assert_allclose(arc[1:, :3], arc[:-1, 3:], atol=1e-6, err_msg="pieces join end to end")
    assert (ccw[:, 3:5] >= 10 - 1e-4).all(), "G3 took the short way, counter-clockwise"
    assert (cw[:, 3] <= 10 + 1e-4).all() and (cw[:, 4] <= 30 + 1e-4).all(), "G2 took the short way, clockwise"
    np.testing.assert_allclose(cw[-1, 3:], [0, 30, 1.4], atol=1e-5)
    np.testing.assert_allclose(segments[-1], [0, 0, 1.4, 5, 0, 1.4], atol=1e-5)
    assert set(seven["roles"]) == {"SKIN"}
    travel = np.asarray(seven["travel"]).reshape(-1, 6)
    np.testing.assert_allclose(travel, [[0, 30, 1.4, 0, 0, 1.4]], atol=1e-5)
    assert eight["index"] == 8 and len(eight["extrude"]) == 6, "absolute E carries over into the next layer"


def test_event_stream_parser_takes_chunks_split_anywhere(module_page: Any) -> None:
    stream = (
        'retry: 2000\n\nid: 1-0\nevent: status\ndata: {"a":\ndata: 1}\n\n'
        ": heartbeat\n\r\nid: 2-0\r\ndata: x\r\n\r\n"
    )
    got = run(
        module_page, "sse.js",
        """(m, text) => {
            const out = [];
            for (let cut = 1; cut < text.length; cut++) {
                const p = new m.SseParser();
                const events = [...p.feed(text.slice(0, cut)), ...p.feed(text.slice(cut))];
                out.push(JSON.stringify({events, retry: p.retryMs}));
            }
            return [...new Set(out)];
        }""",
        stream,
    )  # fmt: skip
    assert len(got) == 1, "the same events wherever the chunks split"
    parsed = json.loads(got[0])
    assert parsed["retry"] == 2000
    assert parsed["events"] == [
        {"type": "status", "data": '{"a":\n1}', "id": "1-0"},
        {"type": "message", "data": "x", "id": "2-0"},
    ]


def test_stl_reader_keeps_component_attributes(module_page: Any) -> None:
    import struct

    triangles = [((0, 0, 0), (10, 0, 0), (0, 10, 0), 1), ((0, 0, 5), (0, 10, 5), (10, 0, 5), 3)]
    data = bytearray(b"Pentaslice model.stl".ljust(80, b" ") + struct.pack("<I", len(triangles)))
    for *corners, attribute in triangles:
        data += struct.pack("<3f", 0, 0, 0) + b"".join(struct.pack("<3f", *v) for v in corners)
        data += struct.pack("<H", attribute)
    got = run(
        module_page, "stl.js",
        """(m, bytes) => {
            const parsed = m.parseStl(new Uint8Array(bytes).buffer);
            let failure = null;
            try { m.parseStl(new TextEncoder().encode("hello").buffer); } catch (e) { failure = e.message; }
            return {attributes: Array.from(parsed.attributes), bounds: parsed.bounds, failure,
                    centres: Object.fromEntries(m.componentCentroids(parsed.positions, parsed.attributes))};
        }""",
        list(data),
    )  # fmt: skip
    assert got["attributes"] == [1, 3]
    assert got["bounds"] == [[0, 0, 0], [10, 10, 5]]
    assert got["centres"]["0"] == pytest.approx([10 / 3, 10 / 3, 0])
    assert got["centres"]["2"] == pytest.approx([10 / 3, 10 / 3, 5])
    assert "not an STL" in got["failure"]
