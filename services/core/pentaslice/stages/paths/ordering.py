"""Print order inside a layer: seams for loops and greedy nearest-neighbour order for paths."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.types import FloatArray
from pentaslice.toolpaths import Role

ALIGNED_DIRECTION = np.array([-1.0, 1.0]) / np.sqrt(2.0)
"""Aligned seams sit on the rear-left side of each loop: a fixed direction keeps them in one
place from layer to layer."""
SHARP_CONCAVE_DEG = 40.0
"""A corner turning away from the material by at least this much hides an aligned seam."""
_SHARP_CONCAVE_RAD = np.radians(SHARP_CONCAVE_DEG)


@dataclass(frozen=True)
class Piece:
    """One extrusion before ordering: a closed ring (first point not repeated) or an open path."""

    role: Role
    points: FloatArray
    """(n, 2) float64 mm."""
    closed: bool
    width_mm: float
    seam_ok: np.ndarray | None = None
    """(n,) bool, loops only: the vertices a seam may go at (``seams.held_seams``); None: any."""


def _sharp_concave(ring: FloatArray) -> np.ndarray:
    """(n,) bool: the ring turns away from the material by at least SHARP_CONCAVE_DEG there.

    Rings keep the material on their left (outers counter-clockwise, holes clockwise), so a right
    turn is a concave corner.
    """
    around = np.concatenate([ring[-1:], ring, ring[:1]])
    steps = around[1:] - around[:-1]
    x_in, y_in, x_out, y_out = steps[:-1, 0], steps[:-1, 1], steps[1:, 0], steps[1:, 1]
    cross = x_in * y_out - y_in * x_out
    dot = x_in * x_out + y_in * y_out
    out: np.ndarray = np.arctan2(-cross, dot) >= _SHARP_CONCAVE_RAD
    return out


def seam_index(ring: FloatArray, mode: str, position: FloatArray | None, allowed: np.ndarray | None = None) -> int:
    """Vertex a loop starts at: ``aligned`` (the sharp concave corner, else the vertex, furthest
    toward a fixed direction, so seams line up from layer to layer), ``rear``
    (largest y, then smallest x) or ``nearest`` (closest to the nozzle); among the ``allowed``
    vertices ((n,) bool) when some are."""
    ok = allowed if allowed is not None and allowed.any() else np.ones(len(ring), dtype=bool)
    if mode == "nearest" and position is not None:
        d2 = ((ring - position) ** 2).sum(axis=1)
        return int(np.argmin(np.where(ok, d2, np.inf)))
    if mode == "rear":
        top = ok & (ring[:, 1] >= ring[ok, 1].max() - 1e-3)
        return int(np.flatnonzero(top)[np.argmin(ring[top, 0])])
    score = np.where(ok, ring @ ALIGNED_DIRECTION, -np.inf)
    corners = np.flatnonzero(_sharp_concave(ring) & ok)
    if len(corners):
        return int(corners[np.argmax(score[corners])])
    return int(np.argmax(score))


def _closed_at(ring: FloatArray, start: int) -> FloatArray:
    out: FloatArray = np.concatenate([ring[start:], ring[: start + 1]])
    return out


def order_pieces(
    pieces: list[Piece], position: FloatArray | None, seam: str
) -> tuple[list[tuple[Piece, FloatArray]], FloatArray | None]:
    """Greedy nearest-neighbour order; open paths may run backwards, loops start at their seam.

    Returns (piece, points in print order (n, 2) float64 mm, loops closed) and the end position.
    """
    if not pieces:
        return [], position
    if len(pieces) == 1 or position is None:
        out: list[tuple[Piece, FloatArray]] = []
        for piece in pieces:
            done, position = _single(piece, position, seam)
            out.extend(done)
        return out, position
    fixed = {
        i: seam_index(p.points, seam, None, p.seam_ok) for i, p in enumerate(pieces) if p.closed and seam != "nearest"
    }
    count = len(pieces)
    # entry points: rows 0..n-1 enter at the start (or seam), rows n..2n-1 enter at the end
    entries = np.array(
        [p.points[fixed.get(i, 0)] for i, p in enumerate(pieces)]
        + [p.points[fixed.get(i, 0) if p.closed else -1] for i, p in enumerate(pieces)]
    )
    anywhere = [i for i, p in enumerate(pieces) if p.closed and i not in fixed]
    used = np.zeros(2 * count, dtype=bool)
    out = []
    for _ in range(count):
        diff = entries - position
        dist = np.einsum("ij,ij->i", diff, diff)
        for i in anywhere:
            if not used[i]:
                # a loop with a free seam can be entered at any vertex: its nearest one counts
                held = pieces[i].seam_ok
                ring = pieces[i].points if held is None else pieces[i].points[held]
                dist[i] = dist[i + count] = float(((ring - position) ** 2).sum(axis=1).min())
        dist[used] = np.inf
        k = int(np.argmin(dist))
        i = k % count
        used[i] = used[i + count] = True
        piece = pieces[i]
        if piece.closed:
            pts = _closed_at(
                piece.points, fixed[i] if i in fixed else seam_index(piece.points, seam, position, piece.seam_ok)
            )
        else:
            pts = piece.points[::-1] if k >= count else piece.points
        out.append((piece, pts))
        position = pts[-1]
    return out, position


def _single(piece: Piece, position: FloatArray | None, seam: str) -> tuple[list[tuple[Piece, FloatArray]], FloatArray]:
    if piece.closed:
        pts = _closed_at(piece.points, seam_index(piece.points, seam, position, piece.seam_ok))
    elif position is not None and _dist2(piece.points[-1], position) < _dist2(piece.points[0], position):
        pts = piece.points[::-1]
    else:
        pts = piece.points
    return [(piece, pts)], pts[-1]


def _dist2(a: FloatArray, b: FloatArray) -> float:
    dx, dy = float(a[0] - b[0]), float(a[1] - b[1])
    return dx * dx + dy * dy
