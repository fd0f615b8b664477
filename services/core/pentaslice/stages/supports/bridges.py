"""Bridges: flat overhangs held by the part on two sides (or all round) that print without support."""

from __future__ import annotations

import numpy as np

from pentaslice.geometry.grids import dilate_8, label_8, max_8, within_distance
from pentaslice.geometry.raycast import SortedHits
from pentaslice.stages.supports.hits import Entries, inside_part
from pentaslice_contracts.settings import SupportSettings

_FLAT_DEG = 10.0
"""Only ceilings within this angle of horizontal are bridged: a bridge is printed as straight lines
in one layer, and a sloped ceiling would need them at several heights."""
_ENCLOSED_SHARE = 0.9
"""A span whose rim rests on the part for at least this share is held all round (a roof over a hole)."""


def bridged_entries(
    entries: Entries, hits: SortedHits, settings: SupportSettings, layer_height_mm: float
) -> np.ndarray:
    """(s,) bool: the entries under a bridgeable span.

    Flat overhang cells at one layer height are grouped into spans (8-connected). A span is
    bridged when the part holds its rim in at least two separate places, or all round, just below
    its height, and no point of it is farther than ``bridge_max_mm / 2`` from where it is held (so spans
    up to ``bridge_max_mm`` long, anchor to anchor, are bridged).
    """
    bridged = np.zeros(len(entries.top), dtype=bool)
    if settings.bridge_max_mm <= 0 or len(entries.top) == 0:
        return bridged
    flat = np.flatnonzero(entries.normal_z < -np.cos(np.radians(_FLAT_DEG)))
    if len(flat) == 0:
        return bridged
    columns = hits.grid.columns
    cell = hits.grid.cell_mm
    # Rounded, not floored: flat ceilings sit on layer boundaries, where float noise would split them.
    level = np.round(entries.top[flat] / layer_height_mm).astype(np.int64)
    for value in np.unique(level):
        members = flat[level == value]
        ray = entries.ray[members]
        col, row = ray % columns, ray // columns
        # A box around the spans with room for the rim and for anchors up to the bridge length away.
        pad = 2
        c0, r0 = int(col.min()) - pad, int(row.min()) - pad
        shape = (int(row.max()) - r0 + pad + 1, int(col.max()) - c0 + pad + 1)
        span = np.zeros(shape, dtype=bool)
        span[row - r0, col - c0] = True
        labels, count = label_8(span)
        rim = dilate_8(span) & ~span
        rim_row, rim_col = np.nonzero(rim)
        rim_ray = (rim_row + r0) * columns + (rim_col + c0)
        valid = (rim_row + r0 >= 0) & (rim_col + c0 >= 0) & (rim_col + c0 < columns)
        z = np.full(len(rim_ray), (value - 1.0) * layer_height_mm)  # a layer under the span
        held = np.zeros(len(rim_ray), dtype=bool)
        held[valid] = inside_part(hits, rim_ray[valid], z[valid])
        anchors = np.zeros(shape, dtype=bool)
        anchors[rim_row[held], rim_col[held]] = True
        ok = _bridgeable(labels, count, rim, anchors, settings.bridge_max_mm / cell)
        bridged[members] = ok[labels[row - r0, col - c0]]
    return bridged


def _bridgeable(labels: np.ndarray, count: int, rim: np.ndarray, anchors: np.ndarray, max_cells: float) -> np.ndarray:
    """(count + 1,) bool by span label (label 0, no span, is False)."""
    ok = np.zeros(count + 1, dtype=bool)
    if not anchors.any():
        return ok
    # Which span each rim cell belongs to: the label of a neighbouring span cell.
    owner = max_8(labels)
    rim_cells = np.bincount(owner[rim], minlength=count + 1)[1:]
    held_cells = np.bincount(owner[anchors], minlength=count + 1)[1:]
    anchor_labels, _ = label_8(anchors)
    pairs = np.unique(np.column_stack([owner[anchors], anchor_labels[anchors]]), axis=0)
    separate = np.bincount(pairs[:, 0], minlength=count + 1)[1:]
    # Distances run centre to centre, and an anchor cell's centre lies half a cell outside the span's
    # edge: half a cell more is half the span measured from its edges, so a span of exactly the bridge
    # length is bridged (as the five-axis stage's fiveaxis/bridges does, and as the printability check allows).
    near = within_distance(anchors, max_cells / 2.0 + 0.5)
    too_far = np.bincount(labels[~near], minlength=count + 1)[1:]
    held_twice = (separate >= 2) | (held_cells >= _ENCLOSED_SHARE * np.maximum(rim_cells, 1))
    ok[1:] = held_twice & (too_far == 0)
    return ok
