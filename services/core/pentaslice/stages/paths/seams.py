"""Seams held from below: a wall loop of a layer partly over air starts and ends over material.

A loop's seam is where it starts and stops, with a retraction and a blob: over air (a span the layer
bridges, an overhang's edge) that end has nothing to stick to, so the strand hangs from there and
the bridge or overhang it belongs to loses an anchor. On such layers each loop's vertices are marked
with whether the layer below (or the support under the layer) holds them (``hold.Hold.held``); the
seam then goes at a held vertex by the usual rule, as PrusaSlicer's seam placer keeps seams off
overhangs. Layers wholly over material keep every vertex (no marks, no cost).
"""

from __future__ import annotations

from dataclasses import replace

from pentaslice.stages.paths.hold import Hold
from pentaslice.stages.paths.island import IslandPlan, with_walls
from pentaslice.stages.paths.ordering import Piece


def held_seams(islands: list[IslandPlan], hold: Hold) -> list[IslandPlan]:
    """``islands`` of a layer partly over air, their loops marked where ``hold`` holds them."""
    return with_walls(islands, lambda piece: _marked(piece, hold))


def _marked(piece: Piece, hold: Hold) -> Piece:
    if not piece.closed:
        return piece
    held = hold.held(piece.points)
    # every vertex held: any seam is fine; none held: no choice to make
    return piece if held.all() or not held.any() else replace(piece, seam_ok=held)
