"""``plan_paths``: walls, gap fill, skins and infill per island, and support, ordered, with travels."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import manifold3d as mf
import numpy as np

from pentaslice.geometry.tolerance import DEFAULT_TOLERANCE, Tolerance
from pentaslice.geometry.types import FloatArray
from pentaslice.layers import Layer, LayerCover, LayerStack
from pentaslice.stages.paths.bridges import bridge_lines, island_bridges
from pentaslice.stages.paths.hold import layer_hold
from pentaslice.stages.paths.infill import Owned, infill_lines, skin_lines
from pentaslice.stages.paths.island import IslandPlan, plan_island
from pentaslice.stages.paths.layer_pool import in_order
from pentaslice.stages.paths.moves import LayerFrame, layer_moves, outline_edges
from pentaslice.stages.paths.ordering import Piece, order_pieces
from pentaslice.stages.paths.seams import held_seams
from pentaslice.stages.paths.sections import area_section, inset, parts, rings
from pentaslice.stages.paths.skin_edges import skin_above, skin_edge_lines
from pentaslice.stages.paths.skins import SparseMask, sparse_masks
from pentaslice.stages.paths.spacing import line_spacing_mm
from pentaslice.stages.paths.spans import straight_spans
from pentaslice.stages.paths.support import SupportLayer, order_support, plan_support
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
    islands: list[IslandPlan],
    layer_index: int,
    width: float,
    spacing: float,
    s: PathSettings,
    skins_above: list[mf.CrossSection],
) -> tuple[list[list[Piece]], list[list[Piece]]]:
    """Skin and infill pieces per island; every island of the layer is hatched in one pass. The edges
    of ``skins_above`` (the skin of the layers above) that run over sparse infill are traced as infill."""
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
    if skins_above:
        lines = lines + skin_edge_lines(skins_above, [i.sparse for i in islands], width, max(width, s.min_feature_mm))
    infill = _by_island(count, lines, Role.INFILL, False, width)
    for n, extra in enumerate(_by_island(count, loops, Role.INFILL, True, width)):
        infill[n].extend(extra)
    skins = _by_island(count, skin, Role.SKIN, False, width)
    for n, island in enumerate(islands):
        for bridge in island.bridges:
            skins[n].extend(Piece(Role.SKIN, p, False, width) for p in bridge_lines(bridge, spacing, s.min_feature_mm))
    return skins, infill


class _Under:
    """What may hold each layer up: the part's layer below (``coarse`` sections) and, when support is
    printed, the support areas of the layers up to ``z_gap_mm`` under the layer (grown by ``xy_gap_mm``:
    the support keeps that gap from the part, and the part above spans it)."""

    def __init__(self, stack: LayerStack, coarse: list[mf.CrossSection], support: SupportSettings | None) -> None:
        self.layers = stack.layers
        self.coarse = coarse
        self.support = support if support is not None and support.mode != "none" else None
        self._held: dict[int, mf.CrossSection] = {}
        self._under: dict[int, mf.CrossSection | None] = {}

    def _support_at(self, j: int) -> mf.CrossSection:
        if j not in self._held:
            layer, sup = self.layers[j], self.support
            assert sup is not None
            pieces = [area_section(a, MASK_SIMPLIFY_MM) for a in (layer.support, layer.support_interface)]
            held = mf.CrossSection.compose([p for p in pieces if not p.is_empty()])
            self._held[j] = inset(held, sup.xy_gap_mm)
        return self._held[j]

    def support_under(self, n: int) -> mf.CrossSection | None:
        """The support holding layer ``n`` up (its top at most ``z_gap_mm`` under the layer), or None."""
        if self.support is None:
            return None
        if n not in self._under:  # asked for by the bridges and by the seams of the same layer
            self._under = {n: self._support_under(n)}
        return self._under[n]

    def _support_under(self, n: int) -> mf.CrossSection | None:
        assert self.support is not None
        lowest = self.layers[n].bottom_mm - self.support.z_gap_mm - 1e-3  # 1 um: rounding of the heights
        found = []
        for j in range(n - 1, -1, -1):
            if self.layers[j].z_mm < lowest:
                break
            if not (self.layers[j].support.is_empty and self.layers[j].support_interface.is_empty):
                found.append(self._support_at(j))
        if not found:
            return None
        return found[0] if len(found) == 1 else mf.CrossSection.compose(found)


def _with_bridges(
    islands: list[IslandPlan], n: int, under: _Under, width: float, spacing: float, s: PathSettings
) -> list[IslandPlan]:
    """The islands with their skin over air (not over layer ``n - 1`` nor support) taken out as bridges.

    One boolean per layer that has any solid region (its solid against the layer below); everything
    else only on the few layers where some of it is over air.
    """
    holding = [k for k, island in enumerate(islands) if not island.solid.is_empty()]
    if n == 0 or not holding:
        return islands
    # a span narrower than two widths is no bridge (island_bridges drops it): it holds a disc that wide
    least = np.pi * width * width
    solids = [islands[k].solid for k in holding]
    span = (solids[0] if len(solids) == 1 else mf.CrossSection.compose(solids)) - under.coarse[n - 1]
    if span.area() < least:
        return islands
    support = under.support_under(n)
    if support is not None:
        span = span - support
        if span.area() < least:
            return islands
    air = under.coarse[n] - under.coarse[n - 1]
    if support is not None:
        air = air - support
    anchor = max(width, s.skin_anchor_mm)
    out = list(islands)
    for k in holding:
        island = islands[k]
        own = span if len(holding) == 1 else span ^ island.solid
        if own.area() < least:
            continue
        found = island_bridges(island.solid, island.sparse, own, air, width, spacing, anchor, s.min_feature_mm)
        if found is not None:
            out[k] = replace(island, solid=found.solid, sparse=found.sparse, bridges=found.bridges)
    return out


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
    island: _Walled, skin: list[Piece], infill: list[Piece], s: PathSettings
) -> list[tuple[list[Piece], str]]:
    """Walls (inner first unless ``outer_wall_first``), then gap fill, then skin and infill together."""
    levels = island.wall_levels if s.outer_wall_first else island.wall_levels[::-1]
    groups = [(list(lv), s.seam) for lv in levels]
    return [*groups, (list(island.gap_fill), "nearest"), ([*skin, *infill], "nearest")]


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
    islands: Sequence[_Walled],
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


@dataclass(frozen=True)
class _Walled:
    """What ordering needs of one island: where it is, its walls and its gap fill."""

    outline: FloatArray
    wall_levels: tuple[tuple[Piece, ...], ...]
    gap_fill: tuple[Piece, ...]


@dataclass(frozen=True)
class _LayerPieces:
    """Layer ``n``'s extrusions before ordering: everything that does not depend on where the nozzle
    comes from, so layers can be worked out in any order (and in other processes)."""

    islands: tuple[_Walled, ...]
    skin: list[list[Piece]]
    infill: list[list[Piece]]
    held: SupportLayer
    walls: FloatArray
    """(e, 2, 2) float64 mm: the island and support outlines, which a travel crosses like a wall."""
    thin_regions: int


def _layer_pieces(
    n: int,
    layer: Layer,
    section: mf.CrossSection,
    mask: SparseMask,
    s: PathSettings,
    support: SupportSettings | None,
    simplify_mm: float,
    below: _Under | None,
    on_bed: bool,
    above: Sequence[tuple[mf.CrossSection, SparseMask]] = (),
) -> _LayerPieces:
    """Layer ``n``'s walls, skins, infill and support (see ``plan_paths``); ``above``: the sections and
    sparse masks of the layers whose skin edges this layer holds up (``skin_edge_support_layers``)."""
    width = _width(n, on_bed, s)
    spacing = line_spacing_mm(width, layer.height_mm)
    islands = [plan_island(part, mask, width, spacing, s) for part in parts(section)]
    if below is not None:
        islands = _with_bridges(islands, n, below, width, spacing, s)
        hold = layer_hold(below.coarse[n], below.coarse[n - 1], lambda: below.support_under(n), width) if n else None
        if hold is not None:
            islands = held_seams(straight_spans(islands, hold), hold)
    skins_above = [skin_above(a, m, s.wall_count, spacing, s.skin_anchor_mm) for a, m in above]
    skin, infill = _fill_pieces(islands, layer.index, width, spacing, s, [k for k in skins_above if not k.is_empty()])
    held = plan_support(layer, width, s, support, simplify_mm)
    return _LayerPieces(
        tuple(_Walled(i.outline, i.wall_levels, i.gap_fill) for i in islands),
        skin,
        infill,
        held,
        outline_edges(rings(section) + list(held.outline)),
        sum(i.thin_regions for i in islands),
    )


def _ordered_layer(
    pieces: _LayerPieces, layer: Layer, position: FloatArray | None, s: PathSettings
) -> tuple[LayerPlan, FloatArray | None]:
    """The layer's support first, then its islands, nearest first from where the last layer ended."""
    under, here = order_support(pieces.held, position)
    ordered, _ = _order_layer(pieces.islands, pieces.skin, pieces.infill, here, s)
    moves, end = layer_moves(under + ordered, LayerFrame(layer.z_mm, layer.height_mm, pieces.walls), position, s)
    return LayerPlan(layer.index, layer.z_mm, layer.height_mm, moves), end


def _width(n: int, on_bed: bool, s: PathSettings) -> float:
    return s.first_layer_line_width_mm if n == 0 and on_bed else s.line_width_mm


def _masks(coarse: list[mf.CrossSection], cover: LayerCover | None, s: PathSettings) -> list[SparseMask]:
    """Where each layer may stay sparse: covered by ``top_layers`` above and ``bottom_layers`` below."""
    if cover is None:
        return sparse_masks(coarse, s.top_layers, s.bottom_layers)
    whole = [area_section(a, MASK_SIMPLIFY_MM) for a in (*cover.below, *cover.layers, *cover.above)]
    masks = sparse_masks(whole, s.top_layers, s.bottom_layers)
    return masks[len(cover.below) : len(cover.below) + len(coarse)]


def plan_paths(
    stack: LayerStack,
    settings: PathSettings,
    tol: Tolerance = DEFAULT_TOLERANCE,
    progress: Callable[[float], None] | None = None,
    support: SupportSettings | None = None,
    bridges: bool = True,
    cover: LayerCover | None = None,
    on_bed: bool = True,
    workers: int = 1,
) -> Toolpaths:
    """Ordered extrusions and travels for every layer of ``stack``.

    Per island: ``wall_count`` walls, gap fill where no wall fits, solid skin where the layer is
    not covered by ``top_layers`` above or ``bottom_layers`` below, sparse infill elsewhere.
    With ``support`` (and its mode not ``none``), each layer's ``support`` and ``support_interface``
    areas are printed in ``support.style`` (see ``support.py``) before the part's islands: each
    layer ends on the part, and leaves it for the support only at the layer change, when the nozzle
    moves anyway. Without ``support`` the support areas are ignored.
    With ``bridges``, skin over air (over neither the layer below nor printed support) is printed as
    bridges: straight lines across the span, anchored at both ends (see ``bridges.py``); without, every
    skin keeps the alternating skin angle.
    With ``cover`` (a five-axis component), skins follow the whole part's sections instead of the
    stack's own, so faces another component will cover stay sparse. ``on_bed``: the first layer lies on
    the bed (first-layer line width); a component standing on another one prints it like any layer.
    ``progress`` is called with the fraction of layers done (0..1]. ``workers`` > 1: the layers'
    pieces are worked out by that many forked processes (see ``layer_pool``); the result is the same.
    """
    sections = [area_section(layer.area, tol.simplify_mm) for layer in stack.layers]
    coarse = [section.simplify(MASK_SIMPLIFY_MM) for section in sections]
    masks = _masks(coarse, cover, settings)
    below = _Under(stack, coarse, support) if bridges else None
    layers = stack.layers

    # with no infill there is nothing for a traced skin edge to rest on: none is traced
    held_up = settings.skin_edge_support_layers if settings.infill_density_ratio > 0.0 else 0

    def pieces_of(n: int) -> _LayerPieces:
        above = [(sections[k], masks[k]) for k in range(n + 1, min(n + 1 + held_up, len(layers)))]
        return _layer_pieces(
            n, layers[n], sections[n], masks[n], settings, support, tol.simplify_mm, below, on_bed, above
        )

    tally = ThinTally()
    plans: list[LayerPlan] = []
    position: FloatArray | None = None
    # Ordering needs the previous layer's end, so only it runs in sequence, here, as the layers' pieces come.
    for n, pieces in enumerate(in_order(pieces_of, len(layers), workers)):
        plan, position = _ordered_layer(pieces, layers[n], position, settings)
        plans.append(plan)
        tally.add(layers[n].index, pieces.thin_regions, _width(n, on_bed, settings))
        if progress is not None:
            progress((n + 1) / len(layers))
    return Toolpaths(tuple(plans), tuple(tally.warnings(settings.gap_fill)))
