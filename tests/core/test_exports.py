"""Layer exports: SVG, Common Layer Interface and PNG masks, checked by reading each file back."""

from __future__ import annotations

import io
import itertools
import json
import math
import re
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from pentaslice.exports.cli_format import layers_to_cli
from pentaslice.exports.hatching import hatch_island
from pentaslice.exports.png import layers_to_png_zip
from pentaslice.exports.svg import layers_to_svg, layers_to_svg_pages
from pentaslice.geometry.types import Area, Island, Loop
from pentaslice.layers import Layer, LayerStack
from pentaslice_contracts import SettingsError

SVG_NS = {"svg": "http://www.w3.org/2000/svg"}


def rect(x0: float, y0: float, x1: float, y1: float, clockwise: bool = False) -> Loop:
    loop = Loop(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float))
    return loop.reversed() if clockwise else loop


def circle(cx: float, cy: float, r: float, n: int = 64, clockwise: bool = False) -> Loop:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    loop = Loop(np.column_stack([cx + r * np.cos(t), cy + r * np.sin(t)]))
    return loop.reversed() if clockwise else loop


SQUARE_WITH_HOLE = Area((Island(rect(10, 10, 30, 30), (rect(15, 15, 25, 25, clockwise=True),)),))
TWO_ISLANDS = Area((Island(rect(10, 10, 20, 20)), Island(circle(40, 15, 5))))
ISLAND_IN_HOLE = Area(
    (
        Island(rect(10, 10, 40, 40), (rect(15, 15, 35, 35, clockwise=True),)),
        Island(rect(20, 20, 30, 30)),
    )
)
RING = Area((Island(circle(25, 25, 12), (circle(25, 25, 6, clockwise=True),)),))


def make_stack(*areas: Area, height_mm: float = 0.2) -> LayerStack:
    layers = tuple(
        Layer(index=i, z_mm=round((i + 1) * height_mm, 6), height_mm=height_mm, area=a) for i, a in enumerate(areas)
    )
    return LayerStack(layers)


STACK = make_stack(SQUARE_WITH_HOLE, TWO_ISLANDS, ISLAND_IN_HOLE, RING, Area())


def to_shapely(area: Area) -> shapely.Geometry:
    polys = [shapely.Polygon(i.outer.points, [h.points for h in i.holes]) for i in area.islands]
    return shapely.MultiPolygon(polys) if polys else shapely.Polygon()


# --- SVG ---------------------------------------------------------------------------------------


def svg_path_area(d: str, height: float, origin: tuple[float, float]) -> float:
    """Area of an evenodd path made of absolute M...Z rings, back in bed coordinates."""
    total = 0.0
    for ring in re.findall(r"M([^Z]*)Z", d):
        pts = np.array([[float(v) for v in p.split(",")] for p in ring.split()])
        pts[:, 0] += origin[0]
        pts[:, 1] = origin[1] + height - pts[:, 1]
        total += shapely.Polygon(pts).area * (1 if shapely.Polygon(pts).exterior.is_ccw else -1)
    return total


def test_svg_has_one_group_per_layer_with_one_path_per_island() -> None:
    root = ET.fromstring(layers_to_svg(STACK))
    groups = root.findall("svg:g", SVG_NS)
    assert [g.get("id") for g in groups] == [f"layer-{i}" for i in range(len(STACK.layers))]
    assert [float(g.get("data-z", "nan")) for g in groups] == pytest.approx([la.z_mm for la in STACK.layers])
    for group, layer in zip(groups, STACK.layers, strict=True):
        paths = group.findall("svg:path", SVG_NS)
        assert len(paths) == len(layer.area.islands)
        for path, island in zip(paths, layer.area.islands, strict=True):
            assert path.get("fill-rule") == "evenodd"
            assert path.get("d", "").count("M") == len(island.loops)


def test_svg_paths_keep_island_areas_and_orientation_with_y_flipped() -> None:
    root = ET.fromstring(layers_to_svg(STACK))
    viewbox = [float(v) for v in root.get("viewBox", "").split()]
    width, height = viewbox[2], viewbox[3]
    assert root.get("width") == f"{width:g}mm"
    origin = (9.0, 9.0)  # bounding box (10, 10) minus the 1 mm margin
    layer_group = root.findall("svg:g", SVG_NS)[2]  # ISLAND_IN_HOLE
    areas = [svg_path_area(p.get("d", ""), height, origin) for p in layer_group.findall("svg:path", SVG_NS)]
    assert areas == pytest.approx([island.area for island in ISLAND_IN_HOLE.islands])


def test_svg_on_a_bed_uses_the_bed_as_viewbox() -> None:
    root = ET.fromstring(layers_to_svg(STACK, bed_mm=(250, 210)))
    assert root.get("viewBox") == "0 0 250 210"
    d = root.findall("svg:g", SVG_NS)[0].findall("svg:path", SVG_NS)[0].get("d", "")
    first_point = [float(v) for v in d[1:].split()[0].split(",")]
    assert first_point == [10.0, 200.0]  # (10, 10) on the bed is 10 mm above its front edge


def test_svg_pages_give_one_document_per_layer_in_one_frame() -> None:
    pages = list(layers_to_svg_pages(STACK))
    assert [name for name, _ in pages] == [f"layer_{i:05d}.svg" for i in range(len(STACK.layers))]
    boxes = {ET.fromstring(data).get("viewBox") for _, data in pages}
    assert len(boxes) == 1
    assert len(ET.fromstring(pages[1][1]).findall("svg:g/svg:path", SVG_NS)) == 2


# --- CLI ---------------------------------------------------------------------------------------


@dataclass
class CliLayer:
    z: float
    polylines: list[tuple[int, np.ndarray]] = field(default_factory=list)
    hatches: list[np.ndarray] = field(default_factory=list)


def parse_cli(data: bytes) -> tuple[dict[str, str], list[CliLayer]]:
    text = data.decode("ascii")
    header_text, geometry = text.split("$$HEADEREND")
    header = {}
    for line in header_text.split():
        key, _, value = line.partition("/")
        header[key] = value
    layers: list[CliLayer] = []
    assert geometry.strip().startswith("$$GEOMETRYSTART")
    assert geometry.strip().endswith("$$GEOMETRYEND")
    for line in geometry.split():
        key, _, value = line.partition("/")
        fields = value.split(",")
        if key == "$$LAYER":
            layers.append(CliLayer(float(value)))
        elif key == "$$POLYLINE":
            n = int(fields[2])
            pts = np.array([float(v) for v in fields[3:]]).reshape(-1, 2)
            assert len(pts) == n
            layers[-1].polylines.append((int(fields[1]), pts))
        elif key == "$$HATCHES":
            n = int(fields[1])
            seg = np.array([float(v) for v in fields[2:]]).reshape(-1, 2, 2)
            assert len(seg) == n
            layers[-1].hatches.append(seg)
    return header, layers


def test_cli_header_and_layers() -> None:
    header, layers = parse_cli(layers_to_cli(STACK))
    assert list(header)[:2] == ["$$HEADERSTART", "$$ASCII"]
    assert header["$$UNITS"] == "00000.005000"
    assert header["$$VERSION"] == "200"
    assert header["$$LABEL"] == "1,part"
    assert re.fullmatch(r"\d{6}", header["$$DATE"])
    assert int(header["$$LAYERS"]) == len(STACK.layers) == len(layers)
    dims = [float(v) for v in header["$$DIMENSION"].split(",")]
    assert dims == pytest.approx([10, 10, 0, 45, 40, 1.0])
    zs = [la.z for la in layers]
    assert zs == pytest.approx([la.z_mm / 0.005 for la in STACK.layers])
    assert all(b > a for a, b in itertools.pairwise(zs))


def test_cli_polylines_are_closed_and_their_direction_matches_orientation() -> None:
    _, layers = parse_cli(layers_to_cli(STACK))
    for parsed, layer in zip(layers, STACK.layers, strict=True):
        assert len(parsed.polylines) == len(layer.area.loops())
        for (direction, pts), loop in zip(parsed.polylines, layer.area.loops(), strict=True):
            assert np.array_equal(pts[0], pts[-1])
            assert direction == (1 if loop.area > 0 else 0)
            assert shapely.Polygon(pts).exterior.is_ccw == (direction == 1)
            assert np.allclose(pts[:-1] * 0.005, loop.points, atol=0.0025)


@pytest.mark.parametrize("angle_deg", [0.0, 30.0])
def test_cli_hatches_lie_inside_and_cover_each_layer(angle_deg: float) -> None:
    spacing = 0.1
    _, layers = parse_cli(layers_to_cli(STACK, hatch_spacing_mm=spacing, hatch_angle_deg=angle_deg))
    for parsed, layer in zip(layers, STACK.layers, strict=True):
        segments = np.concatenate(parsed.hatches) * 0.005 if parsed.hatches else np.zeros((0, 2, 2))
        region = to_shapely(layer.area)
        mids = shapely.points(segments.mean(axis=1))
        assert shapely.contains(region.buffer(0.005), mids).all()
        length = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1).sum()
        assert length == pytest.approx(layer.area.area / spacing, rel=0.02, abs=1e-9)
        if len(segments):
            delta = segments[:, 1] - segments[:, 0]
            long_enough = np.linalg.norm(delta, axis=1) > 1.0  # rounding to 5 µm units tilts short ones
            direction = np.degrees(np.arctan2(delta[long_enough, 1], delta[long_enough, 0])) % 180
            expected = (angle_deg + 90 * (layer.index % 2)) % 180
            assert np.allclose(direction, expected, atol=0.5)


def test_cli_refuses_bad_units() -> None:
    with pytest.raises(SettingsError, match="units"):
        layers_to_cli(STACK, units_mm=0)


def test_cli_is_deterministic_and_takes_a_date() -> None:
    import datetime

    assert layers_to_cli(STACK) == layers_to_cli(STACK)
    assert b"$$DATE/241226" in layers_to_cli(STACK, date=datetime.date(2026, 12, 24))


@settings(max_examples=40, deadline=None)
@given(
    radii=st.lists(st.floats(3, 10), min_size=5, max_size=24),
    hole=st.floats(0.5, 1.5),
    angle=st.floats(0, 180),
    spacing=st.floats(0.05, 0.5),
)
def test_hatches_fill_star_shapes_with_holes(radii: list[float], hole: float, angle: float, spacing: float) -> None:
    t = np.linspace(0, 2 * np.pi, len(radii), endpoint=False)
    star = Loop(np.column_stack([np.array(radii) * np.cos(t), np.array(radii) * np.sin(t)]) + 7.3)
    island = Island(star, (circle(7.3, 7.3, hole, n=17, clockwise=True),))
    segments = hatch_island(island, spacing, angle)
    region = shapely.Polygon(star.points, [island.holes[0].points])
    assert shapely.contains(region.buffer(1e-6), shapely.points(segments.mean(axis=1))).all()
    length = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1).sum()
    # scanline sampling error is about one spacing times the shape's width
    assert abs(length * spacing - island.area) <= 2 * spacing * 2 * max(radii) * 2


# --- PNG ---------------------------------------------------------------------------------------


def open_zip(data: bytes) -> tuple[dict[str, Any], list[np.ndarray]]:
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        manifest = json.loads(archive.read("manifest.json"))
        images = []
        for entry in manifest["layers"]:
            image = Image.open(io.BytesIO(archive.read(entry["file"])))
            assert image.mode == "L"
            images.append(np.asarray(image))
        names = sorted(n for n in archive.namelist() if n.endswith(".png"))
    assert names == [f"layer_{i:05d}.png" for i in range(len(images))]
    return manifest, images


def pixel_at(manifest: dict[str, Any], image: np.ndarray, x: float, y: float) -> int:
    p = float(manifest["pixel_mm"])
    ox, oy = manifest["origin_mm"]
    col = int((x - ox) / p)
    row = image.shape[0] - 1 - int((y - oy) / p)
    return int(image[row, col])


def test_png_zip_has_one_image_per_layer_of_the_bed_size() -> None:
    manifest, images = open_zip(layers_to_png_zip(STACK, pixel_mm=0.1, bed_mm=(50, 45)))
    assert len(images) == len(STACK.layers)
    assert all(img.shape == (450, 500) for img in images)
    assert manifest["origin_mm"] == [0.0, 0.0]
    assert [e["z_mm"] for e in manifest["layers"]] == [la.z_mm for la in STACK.layers]
    assert images[-1].max() == 0


def test_png_white_pixels_match_layer_area() -> None:
    pixel = 0.05
    _, images = open_zip(layers_to_png_zip(STACK, pixel_mm=pixel))
    for image, layer in zip(images, STACK.layers, strict=True):
        white = np.count_nonzero(image == 255) * pixel**2
        assert white == pytest.approx(layer.area.area, rel=0.03, abs=1e-9)
        assert set(np.unique(image)) <= {0, 255}


def test_png_island_inside_a_hole_is_white_and_y_points_up() -> None:
    manifest, images = open_zip(layers_to_png_zip(STACK, pixel_mm=0.1, bed_mm=(50, 50)))
    island_in_hole = images[2]
    assert pixel_at(manifest, island_in_hole, 25, 25) == 255  # inner island
    assert pixel_at(manifest, island_in_hole, 17, 25) == 0  # the hole around it
    assert pixel_at(manifest, island_in_hole, 12, 25) == 255  # the outer ring
    two = images[1]
    # the circle sits at y 10..20 on a 50 mm bed: in the bottom rows of the image, not the top
    rows = np.nonzero(two.any(axis=1))[0]
    assert rows.min() == pytest.approx(300, abs=2) and rows.max() == pytest.approx(400, abs=2)
    assert pixel_at(manifest, two, 40, 15) == 255


def test_png_refuses_huge_images() -> None:
    with pytest.raises(SettingsError, match="pixel size"):
        layers_to_png_zip(STACK, pixel_mm=0.001, bed_mm=(1000, 1000))


def test_exports_of_an_empty_stack() -> None:
    empty = LayerStack(())
    assert ET.fromstring(layers_to_svg(empty)).findall("svg:g", SVG_NS) == []
    header, layers = parse_cli(layers_to_cli(empty))
    assert int(header["$$LAYERS"]) == 0 and layers == []
    manifest, images = open_zip(layers_to_png_zip(empty))
    assert images == [] and manifest["layers"] == []
    assert math.isfinite(float(manifest["pixel_mm"]))
