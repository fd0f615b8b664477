"""How high the nozzle lifts before the table turns from one component's pose to the next.

A table move (3+2 printing) retracts, lifts straight up from the last point, turns A and C together,
travels at that height above the next component's first point, then goes down. At that height the
nozzle body (its tip cone, then the carriage) must clear everything that turns under it: the
material printed so far and the table's disc. The bound that holds in every pose, the sphere about
the A axis through the farthest part or table point, is the table rim's 60 mm on the paper's machine
whatever the part. A 20 mm part then lifts 45 mm and comes back down at the Z axis's 10 mm/s, about
10 s for every component. So each move gets the least height that clears the body over its own turn,
sampled at poses that move no point more than ``TURN_STEP_MM``, and over the travel after it, and
never more than the sphere bound.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice.kinematics import TableAC
from pentaslice.toolpaths import Extrusion, Toolpaths
from pentaslice_contracts.profiles import NozzleBody

TURN_STEP_MM = 0.5
"""Poses along a turn are sampled so that no obstacle point moves further than this between two."""
SAMPLE_MM = 1.0
"""Printed material is sampled along its paths at this spacing, then kept once per voxel of this size."""
TABLE_STEP_MM = 2.0
"""Spacing of the grid and the rim points that stand for the table's top."""


@dataclass(frozen=True)
class Turn:
    """One table move: from pose ``before`` (A, C degrees) with the nozzle tip at machine ``leave``
    ((3,) mm) to pose ``after`` with the first point of the next component at machine ``arrive``;
    ``printed_layers``: program positions below this one are printed and turn with the table."""

    before: tuple[float, float]
    after: tuple[float, float]
    leave: FloatArray
    arrive: FloatArray
    printed_layers: int


@dataclass(frozen=True)
class _Obstacles:
    """Part-coordinate points ((k, 3) mm) standing for what turns with the table, with ``layer`` ((k,)
    program position of the first layer that prints there, -1 for the table) so that a turn takes only
    what is printed before it."""

    points: FloatArray
    layer: IntArray
    slack_mm: float
    """how far a sampled point may be from the material it stands for (voxel, bead half width)"""


def sphere_height_mm(toolpaths: Toolpaths, kinematics: TableAC, lift_mm: float) -> float:
    """Machine Z (mm) above which the nozzle tip clears the part and the table in every pose, plus ``lift_mm``.

    Whatever the angles, a part point p stays within |c - a| + |p - c| of the A axis point a, so the
    sphere about a through the farthest part point or table rim point (the table's top is part z = 0)
    bounds everything that turns.
    """
    a = np.asarray(kinematics.a_axis_point)
    c = np.asarray(kinematics.c_axis_point)
    part_mm = float(np.linalg.norm(_program_points(toolpaths) - c, axis=1).max(initial=0.0))
    table_mm = math.hypot(kinematics.table_radius_mm, c[2])
    return float(a[2] + np.linalg.norm(c - a) + max(part_mm, table_mm) + lift_mm)


def turn_heights_mm(
    toolpaths: Toolpaths, kinematics: TableAC, body: NozzleBody, turns: Sequence[Turn], lift_mm: float
) -> list[float]:
    """The machine Z each of ``turns`` lifts the nozzle tip to: ``lift_mm`` clear of everything the body
    passes over during the turn and the travel after it (the caller caps it at the sphere bound)."""
    if not turns:
        return []
    obstacles = _obstacles(toolpaths, kinematics)
    return [_turn_height(turn, obstacles, kinematics, body, lift_mm) for turn in turns]


def _turn_height(turn: Turn, obstacles: _Obstacles, kinematics: TableAC, body: NozzleBody, lift_mm: float) -> float:
    points = obstacles.points[obstacles.layer < turn.printed_layers]
    needed = max(float(turn.leave[2]), float(turn.arrive[2]))
    (a0, c0), (a1, c1) = turn.before, turn.after
    reach = _reach_mm(points, kinematics)
    steps = max(1, math.ceil(max(abs(a1 - a0), abs(c1 - c0)) * math.pi / 180.0 * reach / TURN_STEP_MM))
    slack = obstacles.slack_mm + TURN_STEP_MM
    for t in np.linspace(0.0, 1.0, steps + 1):
        machine = kinematics.to_machine(points, a0 + t * (a1 - a0), c0 + t * (c1 - c0))
        distance = np.hypot(machine[:, 0] - turn.leave[0], machine[:, 1] - turn.leave[1])
        needed = max(needed, _clear_above(machine[:, 2], distance, body, slack))
    # The travel at that height, in the new pose: each point's nearest approach to the segment.
    machine = kinematics.to_machine(points, a1, c1)
    needed = max(needed, _clear_above(machine[:, 2], _to_segment(machine[:, :2], turn.leave, turn.arrive), body, slack))
    return needed + lift_mm


def _clear_above(z: FloatArray, distance: FloatArray, body: NozzleBody, slack: float) -> float:
    """The lowest tip Z at which the body's underside clears points at height ``z`` ((k,) mm) and
    horizontal ``distance`` ((k,) mm) from its axis, each grown by ``slack``.

    The underside is the tip cone up to its top ring, then the carriage's flat bottom out to its
    radius; everything within that radius counts, however high (above the carriage is the gantry).
    """
    tan_half = math.tan(math.radians(body.tip_cone_half_angle_deg))
    cone_top = body.cone_length_mm * tan_half
    radius = max(body.carriage_radius_mm, cone_top)
    rho = np.maximum(distance - slack, 0.0)
    near = rho <= radius
    if not near.any():
        return -math.inf
    underside = np.where(rho[near] <= cone_top, rho[near] / tan_half, body.cone_length_mm)
    return float((z[near] + slack - underside).max())


def _to_segment(xy: FloatArray, start: FloatArray, end: FloatArray) -> FloatArray:
    """(k,) mm: distance of each of ``xy`` ((k, 2)) from the segment start -> end (their XY)."""
    a, b = np.asarray(start[:2], dtype=np.float64), np.asarray(end[:2], dtype=np.float64)
    ab = b - a
    length2 = float(ab @ ab)
    t = np.zeros(len(xy)) if length2 == 0.0 else np.clip((xy - a) @ ab / length2, 0.0, 1.0)
    out: FloatArray = np.linalg.norm(xy - (a + t[:, None] * ab), axis=1)
    return out


def _reach_mm(points: FloatArray, kinematics: TableAC) -> float:
    """How far any of ``points`` can be from the A axis: a bound on how far a degree of turn moves it."""
    a = np.asarray(kinematics.a_axis_point)
    c = np.asarray(kinematics.c_axis_point)
    return float(np.linalg.norm(c - a) + np.linalg.norm(points - c, axis=1).max(initial=1.0))


def _obstacles(toolpaths: Toolpaths, kinematics: TableAC) -> _Obstacles:
    """One point (the mean of its samples) per ``SAMPLE_MM`` voxel the extrusions pass through, each
    with the first layer that puts material in it, and the table's top."""
    chunks, layers, half_width = [np.zeros((0, 3))], [np.zeros(0, dtype=np.int64)], 0.0
    for position, plan in enumerate(toolpaths.layers):
        for move in plan.moves:
            if isinstance(move, Extrusion):
                along = _along(move.points, SAMPLE_MM)
                chunks.append(along)
                layers.append(np.full(len(along), position, dtype=np.int64))
                half_width = max(half_width, move.width_mm / 2.0)
    points, layer = np.concatenate(chunks), np.concatenate(layers)
    cells = np.floor(points / SAMPLE_MM).astype(np.int64)
    cells -= cells.min(axis=0, initial=0)
    span = cells.max(axis=0, initial=0) + 1
    keys = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
    unique, inverse = np.unique(keys, return_inverse=True)
    first = np.full(len(unique), len(toolpaths.layers), dtype=np.int64)
    np.minimum.at(first, inverse, layer)
    # One point per voxel, the mean of its samples: a voxel counts for a turn once any layer before it fills it.
    centres = np.zeros((len(unique), 3))
    np.add.at(centres, inverse, points)
    centres /= np.bincount(inverse, minlength=len(unique))[:, None]
    table = kinematics.table_top_points(TABLE_STEP_MM)
    return _Obstacles(
        np.concatenate([centres, table]),
        np.concatenate([first, np.full(len(table), -1, dtype=np.int64)]),
        SAMPLE_MM * math.sqrt(3.0) + half_width,
    )


def _along(points: FloatArray, spacing_mm: float) -> FloatArray:
    """The vertices of a polyline ((n, 3) mm) and points between them at most ``spacing_mm`` apart."""
    if len(points) < 2:
        return np.asarray(points, dtype=np.float64)
    delta = np.diff(points, axis=0)
    pieces = np.maximum(np.ceil(np.linalg.norm(delta, axis=1) / spacing_mm), 1).astype(np.int64)
    segment = np.repeat(np.arange(len(delta)), pieces)
    step = np.arange(len(segment)) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    out: FloatArray = np.concatenate(
        [points[segment] + (step / pieces[segment])[:, None] * delta[segment], points[-1:]]
    )
    return out


def _program_points(toolpaths: Toolpaths) -> FloatArray:
    """(n, 3) float64 mm: every extrusion and travel point of the program, part coordinates."""
    chunks = [np.zeros((0, 3))]
    for plan in toolpaths.layers:
        chunks.extend(m.points if isinstance(m, Extrusion) else np.reshape(m.to, (1, 3)) for m in plan.moves)
    return np.concatenate(chunks)
