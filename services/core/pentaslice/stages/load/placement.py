"""Arrange parts on the bed and check that they fit the build volume."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.types import FloatArray
from pentaslice_contracts.errors import MeshError
from pentaslice_contracts.profiles import PrinterProfile

_FIT_SLACK_MM = 1e-6
"""A part exactly as wide as the bed fits; float noise beyond that is not an overflow."""
_AXES = (("X", "wider"), ("Y", "deeper"), ("Z", "taller"))


@dataclass(frozen=True)
class Arrangement:
    """offsets: (k, 3) float64 mm added to each part; rows: how many shelves along Y were needed."""

    offsets: FloatArray
    rows: int


def arrange_parts(bounds: Sequence[FloatArray], spacing_mm: float, profile: PrinterProfile) -> Arrangement:
    """Offsets that put parts with (2, 3) bounds side by side, centred on the bed, on z = 0.

    Parts go in one row along X in input order when it fits the bed; otherwise they are packed on
    shelves (deepest first) no wider than the bed. The whole group is centred on the bed centre.
    """
    sizes = np.array([b[1] - b[0] for b in bounds]).reshape(-1, 3)
    row_width = sizes[:, 0].sum() + spacing_mm * (len(sizes) - 1)
    if row_width <= profile.bed_x_mm + _FIT_SLACK_MM or len(sizes) == 1:
        corners = np.zeros((len(sizes), 2))
        corners[:, 0] = np.concatenate([[0.0], np.cumsum(sizes[:-1, 0] + spacing_mm)])
        corners[:, 1] = -sizes[:, 1] / 2.0  # centre every part on the row's axis
        rows = 1
    else:
        corners, rows = _shelf_pack(sizes, spacing_mm, profile.bed_x_mm)
    group_low = corners.min(axis=0)
    group_high = (corners + sizes[:, :2]).max(axis=0)
    bed_centre = np.array([profile.bed_x_mm, profile.bed_y_mm]) / 2.0
    shift = bed_centre - (group_low + group_high) / 2.0
    offsets = np.zeros((len(sizes), 3))
    for index, part_bounds in enumerate(bounds):
        offsets[index, :2] = corners[index] + shift - part_bounds[0, :2]
        offsets[index, 2] = 0.0 - part_bounds[0, 2]  # 0.0 - 0.0 is +0.0, not -0.0
    return Arrangement(offsets, rows)


def _shelf_pack(sizes: FloatArray, spacing_mm: float, width_mm: float) -> tuple[FloatArray, int]:
    """(k, 2) min corners of parts packed on shelves along X no wider than width_mm, and the shelf count."""
    corners = np.zeros((len(sizes), 2))
    x = y = shelf_depth = 0.0
    rows = 1
    for index in np.argsort(-sizes[:, 1], kind="stable"):
        width, depth = sizes[index, 0], sizes[index, 1]
        if x > 0.0 and x + width > width_mm + _FIT_SLACK_MM:
            y += shelf_depth + spacing_mm
            x = shelf_depth = 0.0
            rows += 1
        corners[index] = (x, y)
        x += width + spacing_mm
        shelf_depth = max(shelf_depth, depth)
    return corners, rows


def check_build_volume(subject: str, size_mm: FloatArray, profile: PrinterProfile, hint: str) -> None:
    """MeshError saying by how much on which axis when a (3,) size exceeds the build volume.

    subject ends with its verb: "part.stl is", "the 3 parts arranged on the bed take".
    """
    volume = np.array([profile.bed_x_mm, profile.bed_y_mm, profile.height_mm])
    excess = size_mm - volume
    over = [(excess[axis], *_AXES[axis]) for axis in range(3) if excess[axis] > _FIT_SLACK_MM]
    if not over:
        return
    dimensions = " x ".join(f"{value:.1f}" for value in size_mm)
    build = " x ".join(f"{value:g}" for value in volume)
    if len(over) == 1:
        amount, axis, word = over[0]
        what = f"{amount:.1f} mm {word} than the {build} mm build volume in {axis}"
    else:
        parts = " and ".join(f"{amount:.1f} mm {word} in {axis}" for amount, axis, word in over)
        what = f"{parts} than the {build} mm build volume"
    raise MeshError(f"{subject} {dimensions} mm, {what}; {hint}")
