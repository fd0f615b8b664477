"""The extrusions of one layer, concatenated into arrays: moves, filament and arcs for all paths at once."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice.stages.gcode.arcs import BoolArray, fit_arcs
from pentaslice.stages.gcode.extrusion import filament_per_mm, role_speed_mm_s
from pentaslice.toolpaths import Extrusion, LayerPlan, Role
from pentaslice_contracts.profiles import PrinterProfile
from pentaslice_contracts.settings import GcodeSettings

_SAME_POINT_MM = 1e-9


@dataclass(frozen=True)
class LayerPaths:
    """p paths that extrude something (in plan order) made of r moves (lines or arcs), path by path.

    move_path: (len(plan.moves),) int64, the path each plan move became (-1 for travels and for
    extrusions too short to extrude); roles: p roles; first, last: (p, 3) float64 mm end points;
    length_mm, speed_mm_s, e_mm: (p,) float64, nominal speed before any slowdown; flat: (p,) bool, the
    path keeps one Z; has_arc: (p,) bool; row_start: (p + 1,) int64 offsets into the moves;
    start, end: (r, 3) float64 mm; e: (r,) float64 mm of filament; turn: (r,) int64 (0 line, +1 G3,
    -1 G2); centre: (r, 2) float64 mm; points: (k, 3) float64 mm every point visited, with
    tool_axis: (k, 3) the tool axis at each.
    """

    move_path: IntArray
    roles: tuple[Role, ...]
    first: FloatArray
    last: FloatArray
    length_mm: FloatArray
    speed_mm_s: FloatArray
    e_mm: FloatArray
    flat: BoolArray
    has_arc: BoolArray
    row_start: IntArray
    start: FloatArray
    end: FloatArray
    e: FloatArray
    turn: IntArray
    centre: FloatArray
    points: FloatArray
    tool_axis: FloatArray


def _alive_points(extrusions: list[Extrusion]) -> tuple[FloatArray, IntArray, BoolArray]:
    """Points with repeats dropped, their path index, and which paths keep at least one segment."""
    counts = np.array([len(m.points) for m in extrusions])
    points = np.concatenate([m.points for m in extrusions])
    path = np.repeat(np.arange(len(extrusions)), counts)
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    real = (path[1:] == path[:-1]) & (seg > _SAME_POINT_MM)
    keep = np.zeros(len(points), dtype=bool)
    keep[np.concatenate([[0], np.cumsum(counts)[:-1]])] = True
    keep[1:] |= real
    alive = np.bincount(path[1:][real], minlength=len(extrusions)) > 0
    keep &= alive[path]
    return points[keep], path[keep], alive


def layer_paths(
    plan: LayerPlan, index: int, settings: GcodeSettings, profile: PrinterProfile, arcs: bool
) -> LayerPaths:
    """Moves, filament and (when ``arcs``) fitted G2/G3 arcs of every extrusion of ``plan``, the
    ``index``-th layer of the program (layer 0 prints at the first-layer speed)."""
    source = [i for i, m in enumerate(plan.moves) if isinstance(m, Extrusion)]
    extrusions = [m for m in plan.moves if isinstance(m, Extrusion)]
    move_path = np.full(len(plan.moves), -1, dtype=np.int64)
    if not extrusions:
        return _empty(move_path)
    q, qpath_old, alive = _alive_points(extrusions)
    renumber = np.cumsum(alive) - 1
    move_path[np.asarray(source)[alive]] = np.arange(int(alive.sum()))
    kept_paths = [m for m, a in zip(extrusions, alive, strict=True) if a]
    p = len(kept_paths)
    if p == 0:
        return _empty(move_path)
    qpath = renumber[qpath_old]
    same = qpath[1:] == qpath[:-1]
    qseg = np.linalg.norm(np.diff(q, axis=0), axis=1)
    z_step = q[1:, 2] != q[:-1, 2]
    per_mm = np.array([filament_per_mm(m.width_mm, m.height_mm, settings, profile) for m in kept_paths])
    cum_e = np.concatenate([[0.0], np.cumsum(np.where(same, qseg * per_mm[qpath[:-1]], 0.0))])
    if arcs:
        fit = fit_arcs(q[:, :2], settings.arc_tolerance_mm, breaks=~same | z_step)
        kept, turn, centre = fit.kept, fit.direction, fit.centre
    else:
        kept = np.arange(len(q))
        turn = np.zeros(len(q) - 1, dtype=np.int64)
        centre = np.full((len(q) - 1, 2), np.nan)
    a, b = kept[:-1], kept[1:]
    inside = qpath[a] == qpath[b]
    a, b, turn, centre = a[inside], b[inside], turn[inside], centre[inside]
    row_path = qpath[a]
    e_rows = cum_e[b] - cum_e[a]
    point_start = np.searchsorted(qpath, np.arange(p + 1))
    speeds = {role: role_speed_mm_s(role, index, settings) for role in Role}
    return LayerPaths(
        move_path=move_path,
        roles=tuple(m.role for m in kept_paths),
        first=q[point_start[:-1]],
        last=q[point_start[1:] - 1],
        length_mm=np.bincount(qpath[:-1][same], weights=qseg[same], minlength=p).astype(np.float64),
        speed_mm_s=np.array([speeds[m.role] for m in kept_paths]),
        e_mm=np.bincount(row_path, weights=e_rows, minlength=p).astype(np.float64),
        flat=np.bincount(qpath[:-1][same & z_step], minlength=p) == 0,
        has_arc=np.bincount(row_path[turn != 0], minlength=p) > 0,
        row_start=np.searchsorted(row_path, np.arange(p + 1)),
        start=q[a],
        end=q[b],
        e=e_rows,
        turn=turn,
        centre=centre,
        points=q,
        tool_axis=np.asarray([m.tool_axis for m in kept_paths], dtype=np.float64).reshape(-1, 3)[qpath],
    )


def _empty(move_path: IntArray) -> LayerPaths:
    none3 = np.zeros((0, 3))
    none = np.zeros(0)
    return LayerPaths(
        move_path,
        (),
        none3,
        none3,
        none,
        none,
        none,
        np.zeros(0, dtype=bool),
        np.zeros(0, dtype=bool),
        np.zeros(1, dtype=np.int64),
        none3,
        none3,
        none,
        np.zeros(0, dtype=np.int64),
        np.zeros((0, 2)),
        none3,
        none3,
    )
