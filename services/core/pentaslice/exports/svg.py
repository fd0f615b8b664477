"""Layer contours as SVG, modelled on Slic3r's ``--export-svg``: one ``<g>`` per layer.

Coordinates are mm (the viewBox is the export frame), with y flipped so that the picture looks
as the part does from above: SVG's y axis points down, the printer's up.
"""

from __future__ import annotations

from collections.abc import Iterator
from xml.sax.saxutils import quoteattr

import numpy as np

from pentaslice.exports.frame import Frame, export_frame
from pentaslice.geometry.types import Island
from pentaslice.layers import Layer, LayerStack

_XML_HEAD = '<?xml version="1.0" encoding="UTF-8" standalone="yes"?>\n'
_STYLE = "fill:white;stroke:none"


def layers_to_svg(stack: LayerStack, bed_mm: tuple[float, float] | None = None) -> bytes:
    """One SVG document holding every layer, as ``<g id="layer-N" data-z="z_mm">`` groups.

    Each island is one ``<path>`` (outer loop and holes, fill-rule evenodd). The frame is the
    bed when ``bed_mm`` (width, depth) is given, else the stack's bounding box plus a margin.
    """
    frame = export_frame(stack, bed_mm)
    parts = [_XML_HEAD, _svg_open(frame)]
    parts.extend(_layer_group(layer, frame) for layer in stack.layers)
    parts.append("</svg>\n")
    return "".join(parts).encode("utf-8")


def layers_to_svg_pages(stack: LayerStack, bed_mm: tuple[float, float] | None = None) -> Iterator[tuple[str, bytes]]:
    """One SVG document per layer, all in the same frame so they stack: ("layer_00000.svg", bytes)..."""
    frame = export_frame(stack, bed_mm)
    for layer in stack.layers:
        text = "".join([_XML_HEAD, _svg_open(frame), _layer_group(layer, frame), "</svg>\n"])
        yield f"layer_{layer.index:05d}.svg", text.encode("utf-8")


def _svg_open(frame: Frame) -> str:
    width, height = (_num(v) for v in frame.size_mm)
    return (
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}mm" height="{height}mm" '
        f'viewBox="0 0 {width} {height}" style="background-color:black">\n'
    )


def _layer_group(layer: Layer, frame: Frame) -> str:
    islands = layer.area.islands
    paths = "".join(f'  <path fill-rule="evenodd" d="{_island_path(island, frame)}"/>\n' for island in islands)
    z = quoteattr(_num(layer.z_mm))
    return f'<g id="layer-{layer.index}" data-z={z} style="{_STYLE}">\n{paths}</g>\n'


def _island_path(island: Island, frame: Frame) -> str:
    x0 = frame.origin_mm[0]
    top = frame.top_mm
    rings = []
    for loop in island.loops:
        pts = np.column_stack([loop.points[:, 0] - x0, top - loop.points[:, 1]]).round(4)
        coords = " ".join(f"{_num(x)},{_num(y)}" for x, y in pts.tolist())
        rings.append(f"M{coords}Z")
    return "".join(rings)


def _num(value: float) -> str:
    """Shortest text for a value rounded to 0.1 µm (no exponent, no trailing '.0')."""
    rounded = round(float(value), 4) + 0.0  # + 0.0 turns -0.0 into 0.0
    text = repr(rounded)
    return text[:-2] if text.endswith(".0") else text
