"""Layer masks as PNG images in a zip, for DLP and masked-LCD printers.

Each layer is one 8-bit grayscale image, white (255) where there is material. Row 0 is the back
of the bed (largest y), so the image looks like the layer seen from above. Pixel (column c,
row r) has its centre at x = origin_x + (c + 0.5) * pixel_mm, y = top - (r + 0.5) * pixel_mm.
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from PIL import Image, ImageDraw

from pentaslice.exports.frame import Frame, export_frame
from pentaslice.geometry.types import Loop
from pentaslice.layers import Layer, LayerStack
from pentaslice_contracts import SettingsError

MANIFEST_NAME = "manifest.json"
_MAX_PIXELS = 400_000_000
"""Refuse images above this size (400 MB of grayscale) rather than exhaust memory."""
_PNG_COMPRESS_LEVEL = 1
"""Masks are two-tone, so the fastest zlib level already shrinks them ~100 times."""


def layers_to_png_zip(
    stack: LayerStack, pixel_mm: float = 0.05, bed_mm: tuple[float, float] | None = None, *, threads: int = 2
) -> bytes:
    """A zip of ``layer_00000.png``... (one per layer) and ``manifest.json``.

    The images cover the bed (``bed_mm`` = width, depth) or, when it is None, the stack's
    bounding box plus a margin. The manifest gives pixel_mm, origin_mm (the lower-left corner
    of the image in bed coordinates), the image size and each layer's file and z.
    ``threads`` layers are drawn and encoded at once (Pillow releases the GIL while it works);
    memory stays at about that many images, since each PNG goes into the zip as soon as it is made.
    """
    if pixel_mm <= 0:
        raise SettingsError(f"pixel size must be positive, got {pixel_mm} mm")
    frame = export_frame(stack, bed_mm)
    size_px = _image_size(frame, pixel_mm)
    buffer = io.BytesIO()
    entries = []
    # PNG data is already deflated; storing it avoids compressing twice
    with (
        zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_STORED) as archive,
        ThreadPoolExecutor(max(1, threads)) as pool,
    ):
        pngs = pool.map(lambda layer: _layer_png(layer, frame, pixel_mm, size_px), stack.layers)
        for layer, png in zip(stack.layers, pngs, strict=True):
            name = f"layer_{layer.index:05d}.png"
            archive.writestr(name, png)
            entries.append({"index": layer.index, "file": name, "z_mm": layer.z_mm, "height_mm": layer.height_mm})
        manifest = {
            "pixel_mm": pixel_mm,
            "origin_mm": list(frame.origin_mm),
            "width_px": size_px[0],
            "height_px": size_px[1],
            "white_is": "material",
            "row_0_is": "max y",
            "layers": entries,
        }
        archive.writestr(MANIFEST_NAME, json.dumps(manifest, indent=1), compress_type=zipfile.ZIP_DEFLATED)
    return buffer.getvalue()


def render_layer(layer: Layer, frame: Frame, pixel_mm: float, size_px: tuple[int, int]) -> Image.Image:
    """The layer's mask: islands by decreasing outer area, outer filled 255 then holes 0, so an
    island standing inside another's hole is drawn after that hole and stays white."""
    image = Image.new("L", size_px, 0)
    draw = ImageDraw.Draw(image)
    for island in sorted(layer.area.islands, key=lambda i: i.outer.area, reverse=True):
        draw.polygon(_to_pixels(island.outer, frame, pixel_mm), fill=255)
        for hole in island.holes:
            draw.polygon(_to_pixels(hole, frame, pixel_mm), fill=0)
    return image


def _layer_png(layer: Layer, frame: Frame, pixel_mm: float, size_px: tuple[int, int]) -> bytes:
    out = io.BytesIO()
    render_layer(layer, frame, pixel_mm, size_px).save(out, format="PNG", compress_level=_PNG_COMPRESS_LEVEL)
    return out.getvalue()


def _image_size(frame: Frame, pixel_mm: float) -> tuple[int, int]:
    # 1e-9 keeps a bed that is a whole number of pixels from gaining one through rounding
    width = max(1, math.ceil(frame.size_mm[0] / pixel_mm - 1e-9))
    height = max(1, math.ceil(frame.size_mm[1] / pixel_mm - 1e-9))
    if width * height > _MAX_PIXELS:
        raise SettingsError(f"{width} x {height} px images are too large; use a larger pixel size than {pixel_mm} mm")
    return width, height


def _to_pixels(loop: Loop, frame: Frame, pixel_mm: float) -> list[float]:
    """Flat [c0, r0, c1, r1, ...] in PIL's coordinates, where integer values are pixel centres."""
    cols = (loop.points[:, 0] - frame.origin_mm[0]) / pixel_mm - 0.5
    rows = (frame.top_mm - loop.points[:, 1]) / pixel_mm - 0.5
    flat: list[float] = np.column_stack([cols, rows]).ravel().tolist()
    return flat
