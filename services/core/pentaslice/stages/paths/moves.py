"""Turn ordered 2D paths into extrusions and travels, deciding where to retract."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from pentaslice.geometry.types import FloatArray
from pentaslice.stages.paths.ordering import Piece
from pentaslice.toolpaths import Extrusion, Move, Travel
from pentaslice_contracts.settings import PathSettings

SAME_POINT_MM = 1e-6
BRUTE_FORCE_PAIRS = 1 << 17
"""Up to this many travel-edge pairs are tested all at once; beyond, an R-tree picks the pairs."""


@dataclass(frozen=True)
class LayerFrame:
    z_mm: float
    height_mm: float
    outline_edges: FloatArray
    """(e, 2, 2) float64 mm: every edge of the layer's island outlines (holes included)."""


def outline_edges(rings: list[FloatArray]) -> FloatArray:
    if not rings:
        return np.zeros((0, 2, 2))
    starts = np.concatenate(rings)
    ends = np.concatenate([np.concatenate([r[1:], r[:1]]) for r in rings])
    return np.stack([starts, ends], axis=1)


def _cross(u: FloatArray, v: FloatArray) -> FloatArray:
    out: FloatArray = np.subtract(u[..., 0] * v[..., 1], u[..., 1] * v[..., 0])
    return out


def crosses_outline(starts: FloatArray, ends: FloatArray, edges: FloatArray) -> np.ndarray:
    """(t,) bool: the segment starts[i] -> ends[i] ((t, 2) float64 mm) crosses an outline edge.

    Travel ends lie on extrusions, inside the islands, so a segment that crosses no edge stays
    inside: no point-in-polygon test is needed.
    """
    if not len(edges) or not len(starts):
        return np.zeros(len(starts), dtype=bool)
    if len(starts) * len(edges) > BRUTE_FORCE_PAIRS:
        # many islands or holes: let shapely's R-tree find the few pairs that can touch
        tree = shapely.STRtree(shapely.linestrings(edges))
        pairs = tree.query(shapely.linestrings(np.stack([starts, ends], axis=1)), predicate="intersects")
        out = np.zeros(len(starts), dtype=bool)
        out[pairs[0]] = True
        return out
    # Travels are short: boxes that overlap leave few pairs, and only those get the exact test.
    low, high = np.minimum(starts, ends), np.maximum(starts, ends)
    edge_low, edge_high = edges.min(axis=1), edges.max(axis=1)
    travel, edge = np.nonzero(
        (low[:, None, 0] <= edge_high[None, :, 0])
        & (high[:, None, 0] >= edge_low[None, :, 0])
        & (low[:, None, 1] <= edge_high[None, :, 1])
        & (high[:, None, 1] >= edge_low[None, :, 1])
    )
    a, b = edges[edge, 0], edges[edge, 1]
    p, q = starts[travel], ends[travel]
    side_p, side_q = _cross(b - a, p - a), _cross(b - a, q - a)
    side_a, side_b = _cross(q - p, a - p), _cross(q - p, b - p)
    hit = (side_p * side_q < 0) & (side_a * side_b <= 0)
    out = np.zeros(len(starts), dtype=bool)
    out[travel[hit]] = True
    return out


def _needs_retract(starts: FloatArray, ends: FloatArray, edges: FloatArray, settings: PathSettings) -> np.ndarray:
    """(t,) bool: travel i from starts[i] to ends[i] ((t, 2) float64 mm) retracts."""
    length = np.linalg.norm(ends - starts, axis=1)
    retract: np.ndarray = length > settings.retract_min_travel_mm
    if settings.retract_on_wall_crossing:
        check = np.flatnonzero(~retract & (length > SAME_POINT_MM))
        if len(check):
            retract[check] = crosses_outline(starts[check], ends[check], edges)
    return retract


def layer_moves(
    ordered: list[tuple[Piece, FloatArray]], frame: LayerFrame, position: FloatArray | None, settings: PathSettings
) -> tuple[tuple[Move, ...], FloatArray | None]:
    """Moves of one layer: a travel to the first extrusion, then one before every other whose start
    is not where the nozzle is. ``position`` is where the previous layer ended ((2,) or None)."""
    if not ordered:
        return (), position
    # every point of the layer in one array, each extrusion a view of its rows
    sizes = np.array([len(pts) for _, pts in ordered])
    ends = np.cumsum(sizes)
    starts = ends - sizes
    flat = np.empty((int(ends[-1]), 3))
    flat[:, :2] = np.concatenate([pts for _, pts in ordered])
    flat[:, 2] = frame.z_mm
    flat.flags.writeable = False
    heads, tails = flat[starts, :2], flat[ends - 1, :2]
    before = np.concatenate([heads[:1] if position is None else position[None], tails[:-1]])
    needed = np.linalg.norm(heads - before, axis=1) > SAME_POINT_MM
    needed[0] = True
    travel_before = np.flatnonzero(needed)
    retract = _needs_retract(before[travel_before], heads[travel_before], frame.outline_edges, settings)
    retract_at = dict(zip(travel_before.tolist(), retract.tolist(), strict=True))
    moves: list[Move] = []
    spans = zip(starts.tolist(), ends.tolist(), strict=True)
    for n, ((piece, _), (start, end)) in enumerate(zip(ordered, spans, strict=True)):
        if n in retract_at:
            r = bool(retract_at[n])
            moves.append(Travel(flat[start], r, settings.z_hop_mm if r else 0.0))
        moves.append(Extrusion(piece.role, flat[start:end], piece.width_mm, frame.height_mm))
    return tuple(moves), tails[-1]
