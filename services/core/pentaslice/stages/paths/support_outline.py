"""Support outline tracing: the stretches of a support region's edge that no line comes near.

Lines end on edges that cross them, so those edges are held already; an edge running along the
lines can lie almost a spacing from the last one, and the part's edge above it would hang. The
outline is sampled every ``EDGE_SAMPLE_MM``; a sample is near when a line's end or a zigzag
connector lies within reach of it along its ring, or (the few left) a printed line does. The runs
of far samples are traced. Every step works on all rings of the layer at once: a support layer
can have hundreds of such stretches.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice.stages.paths.infill import LineFamily
from pentaslice.stages.paths.ordering import Piece
from pentaslice.toolpaths import Role

EDGE_SAMPLE_MM = 0.5
"""Spacing of the points along a region's outline that are tested for a line near them."""


@dataclass(frozen=True)
class HatchedRegion:
    """Lines linked into zigzags in a region, and what an outline sample needs to know of them.

    chains: (n, 2) float64 mm polylines; loops: the region's rings. ends_ring (c,) int64 / ends_arc
    (c,) float64: the ring and position along it of every printed line's end. links (k, 3) float64:
    ring, from, to (mm along the ring) of every zigzag connector, the short way round. families:
    per line family (angle, spacing, phase) and its printed segments as (s, 3) float64 rows of
    scanline number, start and end along the lines.
    """

    chains: list[FloatArray]
    loops: list[FloatArray]
    ends_ring: IntArray
    ends_arc: FloatArray
    links: FloatArray
    families: list[tuple[LineFamily, FloatArray]]


@dataclass(frozen=True)
class _Samples:
    """Every ring sampled at most a step apart, back to back.

    points: (p, 2) float64 mm; arc: (p,) float64 mm along its ring from the ring's first sample;
    start: (r + 1,) int64 offsets of the rings; step_mm: (p,) float64 distance to the next sample of
    the ring; bend: (p,) bool, the outline turns at the sample (it is not on a straight stretch).
    """

    points: FloatArray
    arc: FloatArray
    start: IntArray
    step_mm: FloatArray
    bend: np.ndarray

    def ring(self, n: int) -> slice:
        return slice(int(self.start[n]), int(self.start[n + 1]))


def _offsets(sizes: IntArray) -> IntArray:
    """(k + 1,) int64 offsets of k blocks of ``sizes`` back to back."""
    out = np.zeros(len(sizes) + 1, dtype=np.int64)
    np.cumsum(sizes, out=out[1:])
    return out


def _cyclic_successor(start: IntArray) -> IntArray:
    """(p,) int64: the next point of the same ring, for rings back to back at offsets ``start``."""
    succ = np.arange(1, int(start[-1]) + 1, dtype=np.int64)
    succ[start[1:] - 1] = start[:-1]
    return succ


def _samples(loops: list[FloatArray], step_mm: float) -> _Samples:
    """The closed rings ``loops`` ((n, 2), first point not repeated) with points at most ``step_mm`` apart."""
    corners = np.concatenate(loops)
    corner_start = _offsets(np.array([len(loop) for loop in loops], dtype=np.int64))
    nxt = corners[_cyclic_successor(corner_start)]
    length = np.linalg.norm(nxt - corners, axis=1)
    counts = np.maximum(1, np.ceil(length / step_mm)).astype(np.int64)
    edge = np.repeat(np.arange(len(corners)), counts)
    t = (np.arange(len(edge)) - np.repeat(np.cumsum(counts) - counts, counts)) / np.repeat(counts, counts)
    points = np.asarray(corners[edge] + t[:, None] * (nxt[edge] - corners[edge]), dtype=np.float64)
    # Distances along each ring summed ring by ring: one running sum over all would round differently.
    parts = [length[a:b] for a, b in pairwise(corner_start.tolist())]
    before = np.concatenate([np.cumsum(part) - part for part in parts])
    arc = np.asarray(before[edge] + t * length[edge], dtype=np.float64)
    start = _offsets(np.add.reduceat(counts, corner_start[:-1]))
    succ = _cyclic_successor(start)
    pred = np.empty_like(succ)
    pred[succ] = np.arange(len(succ))
    into, out_of = points - points[pred], points[succ] - points
    turn = np.abs(into[:, 0] * out_of[:, 1] - into[:, 1] * out_of[:, 0])
    step = np.linalg.norm(out_of, axis=1)
    bend = turn > 1e-6 * (np.linalg.norm(into, axis=1) * step + 1e-12)
    return _Samples(points, arc, start, step, bend)


def _covered(arc: FloatArray, low: FloatArray, high: FloatArray) -> np.ndarray:
    """(p,) bool: positions ``arc`` inside any interval [low, high] (low <= high): the widest
    reach of the intervals starting at or before a position decides, whatever the order."""
    if not len(low):
        return np.zeros(len(arc), dtype=bool)
    order = np.argsort(low, kind="stable")
    reach = np.maximum.accumulate(high[order])
    before = np.searchsorted(low[order], arc, side="right") - 1
    return (before >= 0) & (reach[np.maximum(before, 0)] >= arc)


def _near_by_arc(hatched: HatchedRegion, samples: _Samples, reach: float) -> np.ndarray:
    """(p,) bool: outline samples within ``reach`` along their ring of a line's end, or on a zigzag
    connector (which runs along the ring); most of an outline is settled here, without geometry."""
    near = np.zeros(len(samples.points), dtype=bool)
    end_order = np.argsort(hatched.ends_ring, kind="stable")
    end_ring, end_arc = hatched.ends_ring[end_order], hatched.ends_arc[end_order]
    link_order = np.argsort(hatched.links[:, 0], kind="stable")
    links = hatched.links[link_order]
    bounds: IntArray = np.arange(len(samples.start))
    end_bounds = np.searchsorted(end_ring, bounds).tolist()
    link_bounds = np.searchsorted(links[:, 0], bounds).tolist()
    for n in range(len(samples.start) - 1):
        at_ring = samples.ring(n)
        loop, sample_arc = samples.points[at_ring], samples.arc[at_ring]
        length = float(sample_arc[-1] + np.linalg.norm(loop[0] - loop[-1]))
        here = np.zeros(len(loop), dtype=bool)
        ends = np.sort(end_arc[end_bounds[n] : end_bounds[n + 1]])
        if len(ends):
            wrapped = np.concatenate([ends - length, ends, ends + length])  # the ring is closed
            at = np.searchsorted(wrapped, sample_arc)
            after = np.abs(wrapped[np.minimum(at, len(wrapped) - 1)] - sample_arc)
            before = np.abs(sample_arc - wrapped[np.maximum(at - 1, 0)])
            here |= np.minimum(after, before) <= reach
        low, high = links[link_bounds[n] : link_bounds[n + 1], 1:].T
        straight = low <= high
        here |= _covered(sample_arc, low[straight], high[straight])
        # a connector the short way across the ring's start covers both ends of the ring
        if not straight.all():
            here |= (sample_arc >= low[~straight].min()) | (sample_arc <= high[~straight].max())
        near[at_ring] = here
    return near


def _near_a_line(hatched: HatchedRegion, points: FloatArray, reach: float) -> np.ndarray:
    """(p,) bool: points ((p, 2) float64 mm) within ``reach`` of a printed line of any family.

    Lines of a family are straight and lie on scanlines ``phase + k * spacing`` apart, so only the
    two scanlines either side of a point can be near it; on each, the segment starting last before
    the point (plus the reach) is the only candidate, found by one sorted search.
    """
    near = np.zeros(len(points), dtype=bool)
    for fam, segments in hatched.families:
        if not len(segments):
            continue
        theta = np.radians(fam.angle_deg)
        u = points @ np.array([np.cos(theta), np.sin(theta)])
        v = points @ np.array([-np.sin(theta), np.cos(theta)])
        # One sorted key per segment, scanline first: every |u| stays under half the span.
        span = 2.0 * (float(np.abs(segments[:, 1:]).max() + np.abs(u).max()) + reach) + 10.0
        keys = segments[:, 0] * span + segments[:, 1]
        order = np.argsort(keys)
        keys, line, ends = keys[order], segments[order, 0], segments[order, 2]
        below = np.floor((v - fam.phase_mm) / fam.spacing_mm)
        for k in (below, below + 1.0):
            dv = np.abs(v - (fam.phase_mm + k * fam.spacing_mm))
            du = np.sqrt(np.clip(reach * reach - dv * dv, 0.0, None))
            at = np.searchsorted(keys, k * span + u + du, side="right") - 1
            found = np.maximum(at, 0)
            near |= (dv <= reach) & (at >= 0) & (line[found] == k) & (ends[found] >= u - du)
    return near


def _far_runs(far: np.ndarray, start: IntArray) -> tuple[IntArray, IntArray, IntArray]:
    """The runs of True in ``far``, cyclic per ring (rings back to back at offsets ``start``).

    Returns ring, first (index within the ring) and count per run, (u,) int64 each, ring by ring
    and, in a ring, from its first False sample on (so a run across the ring's start comes first);
    a ring that is far all round is one run of its full length.
    """
    sizes = np.diff(start)
    ring_of = np.repeat(np.arange(len(sizes)), sizes)
    pred = np.arange(-1, len(far) - 1)
    pred[start[:-1]] = start[1:] - 1
    first = np.flatnonzero(far & ~far[pred])
    falses = np.flatnonzero(~far)
    ring = ring_of[first]
    ring_end = start[ring + 1]
    # where each run stops: the next near sample of its ring, or past the ring's end its first near one
    next_false = falses[np.minimum(np.searchsorted(falses, first), len(falses) - 1)]
    first_false = falses[np.searchsorted(falses, start[ring])]
    wraps = (next_false < first) | (next_false >= ring_end)
    count = np.where(wraps, ring_end - first + first_false - start[ring], next_false - first)
    local = first - start[ring]
    whole = np.flatnonzero(np.add.reduceat(far.astype(np.int64), start[:-1]) == sizes)
    ring, count = np.concatenate([ring, whole]), np.concatenate([count, sizes[whole]])
    local = np.concatenate([local, np.zeros(len(whole), np.int64)])
    # a run from the ring's first sample (the last one is near) comes after the ring's other runs
    order = np.lexsort((np.where(local == 0, sizes[ring], local), ring))
    return ring[order], local[order], count[order]


def traced_edges(hatched: HatchedRegion, reach: float, width: float, min_mm: float) -> list[Piece]:
    """The stretches of the region's outline farther than ``reach`` from every line, traced, with
    one sample more at each end; only the samples where the outline turns are kept between.

    Only those stretches are printed (a whole loop on every layer would cost as much again as the
    lines). They repeat layer after layer wherever the region does, so they stack.
    """
    if not hatched.loops:
        return []
    samples = _samples(hatched.loops, EDGE_SAMPLE_MM)
    far = ~_near_by_arc(hatched, samples, reach)
    candidates = np.flatnonzero(far)
    if len(candidates):
        far[candidates[_near_a_line(hatched, samples.points[candidates], reach)]] = False
    ring, local, count = _far_runs(far, samples.start)
    if not len(ring):
        return []
    # every run's samples from one before its first to one after its last, all runs back to back
    sizes = count + 2
    run_of = np.repeat(np.arange(len(ring)), sizes)
    offset = np.arange(int(sizes.sum())) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    ring_sizes = np.diff(samples.start)[ring]
    index = samples.start[ring][run_of] + (local[run_of] - 1 + offset) % ring_sizes[run_of]
    first = np.cumsum(sizes) - sizes
    last = first + sizes - 1
    # the steps between a run's samples: one fewer than its samples
    steps = np.delete(samples.step_mm[index], last)
    long_enough = np.add.reduceat(steps, first - np.arange(len(first))) >= min_mm
    closed = count == ring_sizes
    keep = samples.bend[index]
    keep[first] = True
    keep[last] = True
    kept_points = samples.points[index[keep]]
    kept_bounds = _offsets(np.add.reduceat(keep.astype(np.int64), first)).tolist()
    pieces = []
    for n in np.flatnonzero(long_enough).tolist():
        if closed[n]:
            at_ring = samples.ring(int(ring[n]))
            loop, bend = samples.points[at_ring], samples.bend[at_ring]
            pieces.append(Piece(Role.SUPPORT, loop[bend] if bend.sum() >= 3 else loop, True, width))
        else:
            pieces.append(Piece(Role.SUPPORT, kept_points[kept_bounds[n] : kept_bounds[n + 1]], False, width))
    return pieces
