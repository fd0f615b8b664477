"""Tree supports: branches grow down from tips under the overhangs, merge, and stand on the bed.

The part is read from the vertical rays cast through it: for every horizontal slab between two
*levels* (``z = k * dz``, ``dz`` about ``_STEP_MM``, a whole number of layers) the cells of the ray
grid it occupies, and each cell's distance to them (a 2D distance transform). A branch is a chain of
nodes on cell centres, one per level, joined by straight segments; a horizontal cut through a
segment is a disc whose radius is interpolated between its ends.

Before growing, one pass from the bed upwards marks, per level and per radius class, the cells a
node can stand on with some way down (Cura's "avoidance"): every segment of the way leans at most
``tree_branch_angle_deg`` and keeps its disc ``xy_gap_mm`` clear of the part, plus half its step
(the middle of a leaning segment may pass that much closer than its ends) and half a cell (where
between two rays the part's side lies is unknown). With ``mode='everywhere'`` a way may also end
on the part's top surface.

Growing then goes down level by level, all branches at once. Branches whose nodes are at most two
steps apart merge at a node each of them reaches (mutual nearest pairs, a few rounds per level, so
a cluster can join at once); the others lean towards their nearest neighbour, taking the allowed
step closest to that wish. A branch of ``n`` merged tips has the radius
``tip_radius * n ** (1 / _MERGE_EXPONENT) + _GROWTH * (mm below its highest tip)``, capped at
``tree_max_diameter_mm / 2``: a trunk is thicker than one twig but far thinner than the ``n`` twigs
it replaces, which is where the tree saves material. A branch keeps a way to the bed once it has
one; only branches without one (``everywhere``) end on the part.

The first stretch below a tip (up to ``_TIP_ZONE_MM``) only keeps its own radius clear of the part,
not the XY gap: the overhang it holds often slopes down right beside it, and there the Z gap
rules. Straight runs (the same step and radius change level after level) come out as one segment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pentaslice.geometry.raycast import SortedHits
from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice.stages.supports.tree_segments import Segments
from pentaslice.stages.supports.tree_space import (
    EPS,
    MERGE_ROUNDS,
    TIP_ZONE_MM,
    Part,
    Rules,
    cells_needed,
    part_model,
    reach,
    rules_for,
)
from pentaslice.supports import TreeBranches
from pentaslice_contracts.settings import SupportSettings

Int8Array = NDArray[np.int8]
Uint8Array = NDArray[np.uint8]
BoolArray = NDArray[np.bool_]


def grow_tree(
    tips: FloatArray, solid: SortedHits, settings: SupportSettings, layer_height_mm: float
) -> tuple[TreeBranches, int]:
    """Branches from every tip down to the bed (or, with ``mode='everywhere'``, onto the part).

    tips: (t, 3) float64 mm, the top of each branch (under an overhang, already below the Z gap and
    the interface roof). solid: the part's vertical rays, ``cast_grid(..., (0, 0, 1), cell,
    basis=np.eye(3)).sorted()``, bed at z = 0. Returns the branches and how many tips were left out
    because no way down clear of the part exists from them (within ``TIP_ZONE_MM`` of the tip).
    """
    tips = np.asarray(tips, dtype=np.float64).reshape(-1, 3)
    if len(tips) == 0:
        return TreeBranches.empty(), 0
    alive = np.isfinite(tips).all(axis=1) & (tips[:, 2] > 0)
    tips = tips[alive]
    if len(tips) == 0:
        return TreeBranches.empty(), int((~alive).sum())
    rules = rules_for(settings, layer_height_mm, solid.grid.cell_mm)
    part = part_model(solid, tips, rules, settings)
    bed, anywhere = reach(part, rules)
    branches, dropped = _Grower(part, rules, bed, anywhere).run(tips)
    return branches, dropped + int((~alive).sum())


@dataclass(frozen=True)
class _Join:
    """Branches merging at the next level: label (n,) int64 the group of each branch or -1; per
    group the node x, y (cells), radius (mm) and class."""

    label: IntArray
    x: IntArray
    y: IntArray
    r: FloatArray
    cls: IntArray


class _Grower:
    """Grows all branches down level by level (see the module docstring)."""

    def __init__(self, part: Part, rules: Rules, bed: Int8Array, anywhere: Int8Array | None) -> None:
        self.part, self.rules, self.bed, self.anywhere = part, rules, bed, anywhere
        self.out = Segments([], [], [], [], [], [])
        self.next_id = 0
        # Active branches, all at the current level.
        self.x = np.zeros(0, dtype=np.int64)
        self.y = np.zeros(0, dtype=np.int64)
        self.r = np.zeros(0)
        self.cls = np.zeros(0, dtype=np.int64)
        self.count = np.zeros(0)
        self.top = np.zeros(0)
        self.id = np.zeros(0, dtype=np.int64)

    def run(self, tips: FloatArray) -> tuple[TreeBranches, int]:
        level, x, y, dropped = self._place(tips)
        for k in range(self.part.levels, 0, -1):
            self._enter(tips, level, x, y, k)
            if len(self.x):
                self._land(k)
            if len(self.x):
                self._descend(k)
        self._enter(tips, level, x, y, 0)
        return self.out.joined(), dropped

    # --- tips -------------------------------------------------------------------------------------

    def _place(self, tips: FloatArray) -> tuple[IntArray, IntArray, IntArray, int]:
        """First node of each tip: (level, x, y) per tip, level -1 for the dropped ones (counted).

        The node is the cell nearest the tip, at the highest level within ``TIP_ZONE_MM`` below it,
        that has a way down, is within the lean limit of the tip, and whose column is clear of the
        part between the tip and the node. Tips right above the part's top (``everywhere``) land on it.
        """
        part, rules = self.part, self.rules
        n = len(tips)
        dz = rules.dz_mm
        level = np.full(n, -1, dtype=np.int64)
        x = np.zeros(n, dtype=np.int64)
        y = np.zeros(n, dtype=np.int64)
        at = (tips[:, :2] - part.origin) / rules.cell_mm
        own_slab = np.maximum(np.ceil(tips[:, 2] / dz - EPS).astype(np.int64) - 1, 0)
        if rules.everywhere:
            self._land_tips(tips, at, own_slab, level)
        zone = max(1, math.ceil(TIP_ZONE_MM / dz)) + 1
        for depth in range(zone):
            todo = np.flatnonzero((level == -1) & (own_slab - depth >= 0))
            if len(todo) == 0:
                continue
            k0 = own_slab[todo] - depth
            reach = (tips[todo, 2] - k0 * dz) * rules.tan / rules.cell_mm
            span = math.ceil(float(reach.max()) + 1)
            grid = np.arange(-span, span + 1)
            ox, oy = (a.ravel() for a in np.meshgrid(grid, grid))
            cx = np.rint(at[todo, 0])[:, None].astype(np.int64) + ox
            cy = np.rint(at[todo, 1])[:, None].astype(np.int64) + oy
            far2 = (cx - at[todo, 0][:, None]) ** 2 + (cy - at[todo, 1][:, None]) ** 2
            ok = (far2 <= (reach**2)[:, None] + EPS) & (cx >= 0) & (cx < part.cols) & (cy >= 0) & (cy < part.rows)
            flat = np.clip(cy, 0, part.rows - 1) * part.cols + np.clip(cx, 0, part.cols - 1)
            for s in range(depth):
                ok &= part.dist[(own_slab[todo] - 1 - s)[:, None], flat] >= rules.tip_clear
            on_bed = ok & (self.bed[k0[:, None], flat] > 0)
            if self.anywhere is not None:
                ok &= self.anywhere[k0[:, None], flat] > 0
            else:
                ok = on_bed
            # Only candidates that pass so far need the exact column check.
            rows_ok, cols_ok = np.nonzero(ok)
            clear = ~part.overlaps(flat[rows_ok, cols_ok], k0[rows_ok] * dz, tips[todo[rows_ok], 2])
            ok[rows_ok[~clear], cols_ok[~clear]] = False
            on_bed &= ok
            score = np.where(on_bed, far2, np.where(ok, far2 + 1e6, np.inf))
            best = np.argmin(score, axis=1)
            found = np.isfinite(score[np.arange(len(todo)), best])
            pick = todo[found]
            level[pick] = k0[found]
            x[pick] = cx[found, best[found]]
            y[pick] = cy[found, best[found]]
        dropped = int((level == -1).sum())
        return level, x, y, dropped

    def _land_tips(self, tips: FloatArray, at: FloatArray, own_slab: IntArray, level: IntArray) -> None:
        """Tips whose own slab holds the part's top right below them end on it at once (level -2)."""
        part, rules = self.part, self.rules
        cx = np.clip(np.rint(at[:, 0]).astype(np.int64), 0, part.cols - 1)
        cy = np.clip(np.rint(at[:, 1]).astype(np.int64), 0, part.rows - 1)
        surface = self._surface(cx, cy, tips[:, 2], np.full(len(tips), rules.tip_mm))
        low = own_slab * rules.dz_mm
        land = np.flatnonzero(surface >= low - EPS)
        if len(land) == 0:
            return
        level[land] = -2
        ids = self._ids(len(land))
        lower = tips[land].copy()
        lower[:, 2] = surface[land]
        r = np.full(len(land), rules.tip_mm)
        self.out.add(tips[land], lower, r, r, ids)

    def _enter(self, tips: FloatArray, level: IntArray, x: IntArray, y: IntArray, k: int) -> None:
        new = np.flatnonzero(level == k)
        if len(new) == 0:
            return
        rules = self.rules
        z = k * rules.dz_mm
        ids = self._ids(len(new))
        r = np.full(len(new), rules.tip_mm)
        self.out.add(tips[new], self._points(x[new], y[new], z), r, r, ids)
        if k == 0:
            return
        self.x, self.y = np.append(self.x, x[new]), np.append(self.y, y[new])
        self.r = np.append(self.r, r)
        self.cls = np.append(self.cls, np.zeros(len(new), dtype=np.int64))
        self.count = np.append(self.count, np.ones(len(new)))
        self.top = np.append(self.top, tips[new, 2])
        self.id = np.append(self.id, ids)

    # --- one level down ---------------------------------------------------------------------------

    def _land(self, k: int) -> None:
        """Branches with no way to the bed whose node stands right above the part end on its top."""
        if self.anywhere is None:
            return
        part = self.part
        flat = self.y * part.cols + self.x
        over = (self.bed[k, flat] <= self.cls) & (part.dist[k - 1, flat] == 0)
        if not over.any():
            return
        idx = np.flatnonzero(over)
        z = k * self.rules.dz_mm
        surface = self._surface(self.x[idx], self.y[idx], np.full(len(idx), z), self.r[idx])
        upper = self._points(self.x[idx], self.y[idx], z)
        lower = upper.copy()
        # The part fills the slab below the node, so its top is there; -inf only if the rays disagree.
        lower[:, 2] = np.where(np.isfinite(surface), surface, (k - 1) * self.rules.dz_mm)
        # A node right on the part's top already stands on it.
        drop = lower[:, 2] < z - EPS
        self.out.add(upper[drop], lower[drop], self.r[idx[drop]], self.r[idx[drop]], self.id[idx[drop]])
        self._keep(~over)

    def _descend(self, k: int) -> None:
        """Move every branch from level k to level k - 1: merge the ones close enough, lean the others."""
        rules = self.rules
        z, z_low = k * rules.dz_mm, (k - 1) * rules.dz_mm
        join = self._merge(k)
        alone = join.label < 0
        end_x, end_y = self.x.copy(), self.y.copy()
        radius = self.r.copy()
        cls = self.cls.copy()
        step_x, step_y, step_r, step_cls = self._lean(k, np.flatnonzero(alone))
        end_x[alone], end_y[alone], radius[alone], cls[alone] = step_x, step_y, step_r, step_cls
        members = ~alone
        end_x[members], end_y[members] = join.x[join.label[members]], join.y[join.label[members]]
        shape = np.column_stack([end_x - self.x, end_y - self.y, radius - self.r]).astype(np.float64)
        shape[members] = np.nan
        upper, lower = self._points(self.x, self.y, z), self._points(end_x, end_y, z_low)
        self.out.add(upper, lower, self.r, radius, self.id, shape)
        groups = len(join.x)
        count = np.zeros(groups)
        np.add.at(count, join.label[members], self.count[members])
        top = np.full(groups, -np.inf)
        np.maximum.at(top, join.label[members], self.top[members])
        self.x = np.append(end_x[alone], join.x)
        self.y = np.append(end_y[alone], join.y)
        self.r = np.append(radius[alone], join.r)
        self.cls = np.append(cls[alone], join.cls)
        self.count = np.append(self.count[alone], count)
        self.top = np.append(self.top[alone], top)
        self.id = np.append(self.id[alone], self._ids(groups))

    def _lean(self, k: int, which: IntArray) -> tuple[IntArray, IntArray, FloatArray, IntArray]:
        """Step of each branch in ``which`` to level k - 1: the allowed step closest to its wish.

        Returns the new node (x, y), radius and class. The class goes up when the radius needs it
        and the new node has room for it; otherwise the radius stops at its class.
        """
        part, rules = self.part, self.rules
        z_low = (k - 1) * rules.dz_mm
        steps = rules.steps
        n = len(which)
        x, y, cls = self.x[which], self.y[which], self.cls[which]
        here = y * part.cols + x
        wish = self._wish(k)[which]
        cx, cy = x[:, None] + steps[:, 0], y[:, None] + steps[:, 1]
        flat = np.clip(cy, 0, part.rows - 1) * part.cols + np.clip(cx, 0, part.cols - 1)
        dist_here = part.dist[k - 1, here].astype(np.int64)
        dist_there = part.dist[k - 1, flat].astype(np.int64)
        way = self._ways(k, here, cls, flat)
        desired = rules.radius(self.count[which], self.top[which] - z_low)
        need = np.maximum(cls, rules.class_of(desired))
        score = ((steps[None, :, :] - wish[:, None, :]) ** 2).sum(axis=2).astype(np.float64)
        choice = np.zeros(n, dtype=np.int64)
        chosen = cls.copy()
        done = np.zeros(n, dtype=bool)
        for trial in (need, cls):
            valid = self._valid(trial, dist_here, dist_there, way)
            pick = np.argmin(np.where(valid, score, np.inf), axis=1)
            ok = valid[np.arange(n), pick] & ~done
            choice[ok], chosen[ok] = pick[ok], trial[ok]
            done |= ok
        radius = np.minimum(desired, rules.radii_mm[chosen])
        return x + steps[choice, 0], y + steps[choice, 1], radius, chosen

    def _ways(self, k: int, here: IntArray, cls: IntArray, flat: IntArray) -> Int8Array:
        """(n, m) int8: classes with a way down from each candidate node, for each branch's kind.

        A branch that has a way to the bed keeps one; the others may end on the part.
        """
        way: Int8Array = self.bed[k - 1, flat]
        if self.anywhere is None:
            return way
        to_bed = self.bed[k, here] > cls
        shaped = to_bed.reshape(to_bed.shape + (1,) * (flat.ndim - 1))
        return np.asarray(np.where(shaped, way, self.anywhere[k - 1, flat]), dtype=np.int8)

    def _valid(self, cls: IntArray, dist_here: IntArray, dist_there: IntArray, way: Int8Array) -> BoolArray:
        """(n, steps) bool: the segment from each node to each candidate keeps class ``cls`` clear."""
        need = self.rules.need[cls]
        clear = (dist_here[:, None] >= need) & (dist_there >= need)
        return np.asarray(clear & (way > cls[:, None]), dtype=np.bool_)

    def _wish(self, k: int) -> FloatArray:
        """(n, 2) cells: the step each branch would like, towards its nearest neighbour."""
        rules = self.rules
        n = len(self.x)
        wish = np.zeros((n, 2))
        if n < 2 or rules.move <= 0:
            return wish
        at = np.column_stack([self.x, self.y]).astype(np.float64)
        # Two branches k levels up can still meet if each leans k steps towards the other.
        reach = min(rules.attract, 2 * k * rules.move)
        other, gap = _nearest_other(at, reach)
        has = (other >= 0) & (gap > 0)
        if not has.any():
            return wish
        idx = np.flatnonzero(has)
        j = other[idx]
        mutual = other[j] == idx
        # Of a mutual pair the lighter branch moves more: they meet at their weighted centre.
        share = np.where(mutual, self.count[j] / (self.count[idx] + self.count[j]), 1.0)
        length = np.minimum(gap[idx] * share, rules.move)
        wish[idx] = (at[j] - at[idx]) / gap[idx][:, None] * length[:, None]
        return wish

    def _merge(self, k: int) -> _Join:
        """Group branches whose nodes are close into one node each at level k - 1.

        Rounds of mutual nearest clusters: two clusters join at a node every member reaches within
        the lean limit with its own clearance, and that has a way down for the joined radius class.
        """
        part, rules = self.part, self.rules
        n = len(self.x)
        old = np.column_stack([self.x, self.y]).astype(np.float64)
        label = np.arange(n)
        pos = old.copy()
        weight = self.count.copy()
        weighted = old * weight[:, None]
        top = self.top.copy()
        cls = self.cls.copy()
        radius = self.r.copy()
        alive = np.ones(n, dtype=bool)
        grown = np.zeros(n, dtype=bool)
        here = self.y * part.cols + self.x
        dist_here = part.dist[k - 1, here].astype(np.int64)
        to_bed = np.ones(n, dtype=bool) if self.anywhere is None else self.bed[k, here] > self.cls
        z_low = (k - 1) * rules.dz_mm
        for _ in range(MERGE_ROUNDS if rules.move > 0 else 0):
            reps = np.flatnonzero(alive)
            if len(reps) < 2:
                break
            other, _gap = _nearest_other(pos[reps], 2 * rules.move + EPS)
            a_local = np.flatnonzero(other >= 0)
            b_local = other[a_local]
            keep = (other[b_local] == a_local) & (a_local < b_local)
            a, b = reps[a_local[keep]], reps[b_local[keep]]
            if len(a) == 0:
                break
            pairs = len(a)
            total = weight[a] + weight[b]
            share = (weight[b] / total)[:, None]
            candidates = np.stack(
                [
                    np.rint((weighted[a] + weighted[b]) / total[:, None]),
                    np.rint(pos[a] + (pos[b] - pos[a]) * share),
                    pos[a],
                    pos[b],
                ]
            ).astype(np.int64)
            desired = rules.radius(total, np.maximum(top[a], top[b]) - z_low)
            base = np.maximum(cls[a], cls[b])
            wanted = np.maximum(base, rules.class_of(desired))
            pair_of = np.full(n, -1, dtype=np.int64)
            pair_of[a] = pair_of[b] = np.arange(pairs)
            member_pair = pair_of[label]
            member = np.flatnonzero(member_pair >= 0)
            mp = member_pair[member]
            bed_pair = np.zeros(pairs, dtype=bool)
            np.logical_or.at(bed_pair, mp, to_bed[member])
            chosen = np.full(pairs, -1, dtype=np.int64)
            chosen_cls = base.copy()
            for number, q in enumerate(candidates):
                qx, qy = q[:, 0], q[:, 1]
                flat = np.clip(qy, 0, part.rows - 1) * part.cols + np.clip(qx, 0, part.cols - 1)
                ok = (qx >= 0) & (qx < part.cols) & (qy >= 0) & (qy < part.rows) & (chosen < 0)
                dx, dy = qx[mp] - self.x[member], qy[mp] - self.y[member]
                need = cells_needed(rules.clear[self.cls[member]] + np.hypot(dx, dy) / 2, rules.units)
                d_there = part.dist[k - 1, flat[mp]].astype(np.int64)
                fits = dx * dx + dy * dy <= rules.move**2 + EPS
                fits &= (dist_here[member] >= need) & (d_there >= need)
                np.logical_and.at(ok, mp, fits)
                way = np.where(bed_pair, self.bed[k - 1, flat], self._anywhere(k - 1, flat))
                for trial in (wanted, base):
                    good = ok & (way > trial) & (chosen < 0)
                    chosen[good] = number
                    chosen_cls[good] = trial[good]
            done = chosen >= 0
            if not done.any():
                break
            a, b, pick = a[done], b[done], chosen[done]
            q = candidates[pick, np.flatnonzero(done)]
            remap = np.arange(n)
            remap[b] = a
            label = remap[label]
            pos[a] = q
            weight[a] += weight[b]
            weighted[a] += weighted[b]
            top[a] = np.maximum(top[a], top[b])
            cls[a] = chosen_cls[done]
            radius[a] = np.minimum(desired[done], rules.radii_mm[cls[a]])
            alive[b] = False
            grown[a] = True
        groups = np.flatnonzero(grown & alive)
        index = np.full(n, -1, dtype=np.int64)
        index[groups] = np.arange(len(groups))
        xy = pos[groups].astype(np.int64)
        return _Join(index[label], xy[:, 0], xy[:, 1], radius[groups], cls[groups])

    # --- helpers ----------------------------------------------------------------------------------

    def _anywhere(self, k: int, flat: IntArray) -> Int8Array:
        source = self.bed if self.anywhere is None else self.anywhere
        return np.asarray(source[k, flat], dtype=np.int8)

    def _keep(self, keep: BoolArray) -> None:
        self.x, self.y, self.r = self.x[keep], self.y[keep], self.r[keep]
        self.cls, self.count, self.top, self.id = self.cls[keep], self.count[keep], self.top[keep], self.id[keep]

    def _ids(self, n: int) -> IntArray:
        ids = np.arange(self.next_id, self.next_id + n, dtype=np.int64)
        self.next_id += n
        return ids

    def _points(self, x: IntArray, y: IntArray, z: float | FloatArray) -> FloatArray:
        part, cell = self.part, self.rules.cell_mm
        zs = np.broadcast_to(np.asarray(z, dtype=np.float64), x.shape)
        return np.column_stack([part.origin[0] + x * cell, part.origin[1] + y * cell, zs])

    def _surface(self, x: IntArray, y: IntArray, z: FloatArray, radius: FloatArray) -> FloatArray:
        """(q,) mm the highest top of the part at or below ``z`` under a disc of ``radius`` at each cell."""
        part, cell = self.part, self.rules.cell_mm
        span = math.ceil(float(radius.max()) / cell + 0.5)
        grid = np.arange(-span, span + 1)
        ox, oy = (a.ravel() for a in np.meshgrid(grid, grid))
        # Cells inside the disc only: the part's highest point under it is then under the disc, so the
        # disc's lowest layer rests on it.
        within = (ox * ox + oy * oy) * cell * cell <= radius[:, None] ** 2
        cx = np.clip(x[:, None] + ox, 0, part.cols - 1)
        cy = np.clip(y[:, None] + oy, 0, part.rows - 1)
        flat = cy * part.cols + cx
        top = part.top_below(flat.ravel(), np.repeat(z, len(ox))).reshape(flat.shape)
        return np.asarray(np.where(within, top, -np.inf).max(axis=1), dtype=np.float64)


def _nearest_other(at: FloatArray, bound: float) -> tuple[IntArray, FloatArray]:
    """Each point's nearest other point within ``bound``: (index or -1, distance or inf).

    A point's own entry is not always the first of its two nearest when points coincide.
    """
    from scipy.spatial import cKDTree  # here, not at the top: scipy.spatial costs 0.3 s of start-up, tree supports only

    dist, near = cKDTree(at).query(at, k=2, distance_upper_bound=bound)
    own = near[:, 0] == np.arange(len(at))
    other = np.where(own, near[:, 1], near[:, 0])
    gap = np.where(own, dist[:, 1], dist[:, 0])
    found = np.isfinite(gap) & (other != np.arange(len(at)))
    return np.where(found, other, -1).astype(np.int64), np.where(found, gap, np.inf)
