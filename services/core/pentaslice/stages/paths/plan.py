"""``plan_paths``: walls, gap fill, skins and infill per island, and support, ordered, with travels."""

from __future__ import annotations

from collections.abc import Callable

import manifold3d as mf
import numpy as np

from pentaslice.geometry.tolerance import DEFAULT_TOLERANCE, Tolerance
from pentaslice.geometry.types import FloatArray
from pentaslice.layers import Layer, LayerStack
from pentaslice.stages.paths.infill import Owned, infill_lines, skin_lines
from pentaslice.stages.paths.island import IslandPlan, plan_island
from pentaslice.stages.paths.moves import LayerFrame, layer_moves, outline_edges
from pentaslice.stages.paths.ordering import Piece, order_pieces
from pentaslice.stages.paths.sections import area_section, parts, rings
from pentaslice.stages.paths.skins import SparseMask, sparse_masks
from pentaslice.stages.paths.spacing import line_spacing_mm
from pentaslice.stages.paths.support import order_support, plan_support
from pentaslice.stages.paths.tally import ThinTally
from pentaslice.toolpaths import LayerPlan, Role, Toolpaths
from pentaslice_contracts.settings import PathSettings, SupportSettings

MASK_SIMPLIFY_MM = 0.025
"""Which layers cover which does not need 5 um contours; coarser ones make the window booleans
about twice as fast, and the skin edges they draw lie well inside the walls anyway."""

Ordered = list[tuple[Piece, FloatArray]]


def _by_island(count: int, owned: list[Owned], role: Role, closed: bool, width: float) -> list[list[Piece]]:
    out: list[list[Piece]] = [[] for _ in range(count)]
    for n, path in owned:
        out[n].append(Piece(role, path, closed, width))
    return out


def _fill_pieces(
    islands: list[IslandPlan], layer_index: int, width: float, spacing: float, s: PathSettings
) -> tuple[list[list[Piece]], list[list[Piece]]]:
    """Skin and infill pieces per island; every island of the layer is hatched in one pass."""
    count = len(islands)
    skin = skin_lines([i.solid for i in islands], layer_index, spacing, s.skin_angle_deg, s.min_feature_mm)
    lines, loops = infill_lines(
        [i.sparse for i in islands],
        s.infill_pattern,
        s.infill_density_ratio,
        layer_index,
        width,
        spacing,
        s.infill_angle_deg,
        s.min_feature_mm,
    )
    infill = _by_island(count, lines, Role.INFILL, False, width)
    for n, extra in enumerate(_by_island(count, loops, Role.INFILL, True, width)):
        infill[n].extend(extra)
    return _by_island(count, skin, Role.SKIN, False, width), infill


def _order_island(
    groups: list[tuple[list[Piece], str]], position: FloatArray | None
) -> tuple[Ordered, FloatArray | None]:
    """Each group in turn, nearest first inside it, with the seam mode it names."""
    out: Ordered = []
    for pieces, seam in groups:
        ordered, position = order_pieces(pieces, position, seam)
        out.extend(ordered)
    return out, position


def _island_groups(
    island: IslandPlan, skin: list[Piece], infill: list[Piece], s: PathSettings
) -> list[tuple[list[Piece], str]]:
    """Walls (inner first unless ``outer_wall_first``), then gap fill, skin and infill."""
    levels = island.wall_levels if s.outer_wall_first else island.wall_levels[::-1]
    groups = [(list(lv), s.seam) for lv in levels]
    return [*groups, (list(island.gap_fill), "nearest"), (skin, "nearest"), (infill, "nearest")]


def _nearest_island(outlines: list[FloatArray], boxes: FloatArray, left: np.ndarray, here: FloatArray) -> int:
    """Index of the island (among ``left``) with the outline point nearest ``here``.

    Distance to an island's bounding box ((n, 4) float64 mm) is a lower bound on the distance to
    its outline, so islands are checked nearest box first and the search stops once no box can
    beat the best outline found: with hundreds of islands only a few outlines are measured.
    """
    candidates = np.flatnonzero(left)
    b = boxes[candidates]
    gap_x = np.maximum(np.maximum(b[:, 0] - here[0], here[0] - b[:, 2]), 0.0)
    gap_y = np.maximum(np.maximum(b[:, 1] - here[1], here[1] - b[:, 3]), 0.0)
    bound = gap_x * gap_x + gap_y * gap_y
    best, best_d = int(candidates[0]), np.inf
    for k in np.argsort(bound).tolist():
        if bound[k] >= best_d:
            break
        n = int(candidates[k])
        diff = outlines[n] - here
        d = float(np.einsum("ij,ij->i", diff, diff).min())
        if d < best_d:
            best, best_d = n, d
    return best


def _order_layer(
    islands: list[IslandPlan],
    skin: list[list[Piece]],
    infill: list[list[Piece]],
    position: FloatArray | None,
    s: PathSettings,
) -> tuple[Ordered, FloatArray | None]:
    """Islands nearest first; before anything is printed the nozzle is taken to be at the origin."""
    outlines = [i.outline for i in islands]
    boxes = np.array([[*o.min(axis=0), *o.max(axis=0)] for o in outlines]).reshape(-1, 4)
    left = np.ones(len(islands), dtype=bool)
    out: Ordered = []
    here = np.zeros(2) if position is None else position
    for _ in range(len(islands)):
        n = _nearest_island(outlines, boxes, left, here)
        left[n] = False
        ordered, position = _order_island(_island_groups(islands[n], skin[n], infill[n], s), here)
        here = position if position is not None else here
        out.extend(ordered)
    return out, position


def _plan_layer(
    layer: Layer,
    section: mf.CrossSection,
    mask: SparseMask,
    first: bool,
    position: FloatArray | None,
    s: PathSettings,
    support: SupportSettings | None,
    simplify_mm: float,
) -> tuple[LayerPlan, FloatArray | None, int]:
    """One layer: its support first, then the part's islands (see ``plan_paths``)."""
    width = s.first_layer_line_width_mm if first else s.line_width_mm
    spacing = line_spacing_mm(width, layer.height_mm)
    islands = [plan_island(part, mask, width, spacing, s) for part in parts(section)]
    skin, infill = _fill_pieces(islands, layer.index, width, spacing, s)
    held = plan_support(layer, width, s, support, simplify_mm)
    under, here = order_support(held, position)
    ordered, _ = _order_layer(islands, skin, infill, here, s)
    # support outlines count as walls too: a travel across them retracts like one across the part
    frame = LayerFrame(layer.z_mm, layer.height_mm, outline_edges(rings(section) + list(held.outline)))
    moves, end = layer_moves(under + ordered, frame, position, s)
    plan = LayerPlan(layer.index, layer.z_mm, layer.height_mm, moves)
    return plan, end, sum(i.thin_regions for i in islands)


def plan_paths(
    stack: LayerStack,
    settings: PathSettings,
    tol: Tolerance = DEFAULT_TOLERANCE,
    progress: Callable[[float], None] | None = None,
    support: SupportSettings | None = None,
) -> Toolpaths:
    """Ordered extrusions and travels for every layer of ``stack``.

    Per island: ``wall_count`` walls, gap fill where no wall fits, solid skin where the layer is
    not covered by ``top_layers`` above or ``bottom_layers`` below, sparse infill elsewhere.
    With ``support`` (and its mode not ``none``), each layer's ``support`` and ``support_interface``
    areas are printed in ``support.style`` (see ``support.py``) before the part's islands: each
    layer ends on the part, and leaves it for the support only at the layer change, when the nozzle
    moves anyway. Without ``support`` the support areas are ignored.
    ``progress`` is called with the fraction of layers done (0..1].
    """
    sections = [area_section(layer.area, tol.simplify_mm) for layer in stack.layers]
    coarse = [section.simplify(MASK_SIMPLIFY_MM) for section in sections]
    masks = sparse_masks(coarse, settings.top_layers, settings.bottom_layers)
    tally = ThinTally()
    plans: list[LayerPlan] = []
    position: FloatArray | None = None
    for n, layer in enumerate(stack.layers):
        plan, position, thin = _plan_layer(
            layer, sections[n], masks[n], n == 0, position, settings, support, tol.simplify_mm
        )
        plans.append(plan)
        tally.add(layer.index, thin, settings.first_layer_line_width_mm if n == 0 else settings.line_width_mm)
        if progress is not None:
            progress((n + 1) / len(stack.layers))
    return Toolpaths(tuple(plans), tuple(tally.warnings(settings.gap_fill)))
