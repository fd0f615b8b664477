"""Five-axis paths: each component planned in its frame like a planar stack, then turned back.

The planner sees a component as an ordinary stack standing on z = 0; only its skins come from
the whole part (``LayerCover``), and only a component on the bed gets first-layer widths. The
result is in part coordinates, each layer carrying its component and build direction as tool axis.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from pentaslice.geometry.tolerance import DEFAULT_TOLERANCE, Tolerance
from pentaslice.layers import ComponentSlices
from pentaslice.stages.paths.plan import plan_paths
from pentaslice.toolpaths import Extrusion, LayerPlan, Move, Toolpaths, Travel
from pentaslice_contracts.settings import PathSettings


def _to_part(plan: LayerPlan, piece: ComponentSlices) -> LayerPlan:
    axis = piece.direction
    moves: list[Move] = []
    for move in plan.moves:
        if isinstance(move, Extrusion):
            moves.append(Extrusion(move.role, piece.to_part(move.points), move.width_mm, move.height_mm, axis))
        else:
            moves.append(Travel(piece.to_part(move.to[None])[0], move.retract, move.z_hop_mm))
    return LayerPlan(plan.index, plan.z_mm + piece.base_mm, plan.height_mm, tuple(moves), piece.component, axis)


def plan_component_paths(
    pieces: Sequence[ComponentSlices],
    settings: PathSettings,
    tol: Tolerance = DEFAULT_TOLERANCE,
    progress: Callable[[float], None] | None = None,
    workers: int = 1,
) -> Toolpaths:
    """Toolpaths of every component in print order, in part coordinates (``LayerPlan.z_mm`` along its tool axis);
    ``workers``: processes each component's per-layer work may fork (``plan_paths``)."""
    layers: list[LayerPlan] = []
    warnings: list[str] = []
    total = sum(len(p.stack.layers) for p in pieces) or 1
    done = 0
    for piece in pieces:
        report = None
        if progress is not None:
            count = len(piece.stack.layers)
            report = (lambda s, n: lambda f: progress((s + f * n) / total))(done, count)
        planned = plan_paths(
            piece.stack, settings, tol, report, cover=piece.cover, on_bed=piece.on_bed, workers=workers
        )
        layers.extend(_to_part(plan, piece) for plan in planned.layers)
        warnings.extend(f"component {piece.component}: {w}" for w in planned.warnings)
        done += len(piece.stack.layers)
    return Toolpaths(tuple(layers), tuple(warnings))
