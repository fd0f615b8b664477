"""Print-time estimate: Marlin-style trapezoid planning with junction-deviation corner speeds.

Every move gets a nominal speed (its feedrate, capped per axis by the machine's maximum speeds), an
acceleration (capped per axis) and an entry speed limit from the junction with the move before it
(Marlin's junction-deviation formula, with its small-segment arc rule). The forward and backward
passes of the planner are prefix minima in squared-speed space, so they run vectorized: the forward
limit w[k+1] <= w[k] + 2 a[k] d[k] over all k is w = S + minimum.accumulate(cap - S), S = cumsum(2 a d).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice_contracts.profiles import MachineLimits

_STRAIGHT_SIN = 1.0 - 1e-12
_SMALL_SEGMENT_MM = 1.0
_MIN_JUNCTION_THETA = 0.033
"""Marlin's small-segment rule approximates acos and bottoms out here, which avoids dividing by zero."""


@dataclass(frozen=True)
class Estimate:
    """Print time and filament of a program; ``layer_times_s`` has one entry per layer (0-based)."""

    print_time_s: float
    filament_mm: float
    filament_mm3: float
    filament_g: float
    layer_times_s: tuple[float, ...]


@dataclass(frozen=True)
class Motion:
    """n moves in execution order, the input of the planner.

    start, end: (n, 3) float64 mm; e: (n,) float64 mm of filament (negative retracts);
    feed_mm_s: (n,) float64; arc: (n,) int64, 0 for a line, +1 counter-clockwise (G3), -1 clockwise (G2);
    centre: (n, 2) float64 mm, the arc centre (ignored for lines); layer: (n,) int64, -1 outside layers.
    """

    start: FloatArray
    end: FloatArray
    e: FloatArray
    feed_mm_s: FloatArray
    arc: IntArray
    centre: FloatArray
    layer: IntArray


def _arc_geometry(m: Motion, delta: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Path length ((n,) mm), entry and exit tangents ((n, 3)) and radius ((n,) mm, inf for lines)."""
    chord = np.linalg.norm(delta, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = delta / chord[:, None]
    length, tangent_in, tangent_out = chord, unit.copy(), unit.copy()
    radius = np.full(len(chord), np.inf)
    arcs = np.flatnonzero(m.arc != 0)
    if len(arcs):
        turn = m.arc[arcs].astype(np.float64)
        rel0 = m.start[arcs, :2] - m.centre[arcs]
        rel1 = m.end[arcs, :2] - m.centre[arcs]
        r = np.hypot(rel0[:, 0], rel0[:, 1])
        a0 = np.arctan2(rel0[:, 1], rel0[:, 0])
        a1 = np.arctan2(rel1[:, 1], rel1[:, 0])
        sweep = ((a1 - a0) * turn) % (2.0 * np.pi)
        sweep = np.where(sweep < 1e-9, 2.0 * np.pi, sweep)
        dz = delta[arcs, 2]
        arc_len = np.hypot(r * sweep, dz)
        length = length.copy()
        length[arcs] = arc_len
        radius[arcs] = r
        for rel, target in ((rel0, tangent_in), (rel1, tangent_out)):
            planar = np.stack([-rel[:, 1] * turn, rel[:, 0] * turn], axis=1) * (r * sweep / arc_len)[:, None]
            target[arcs] = np.column_stack([planar / np.maximum(r, 1e-12)[:, None], dz / arc_len])
    return length, tangent_in, tangent_out, radius


def _nominal(
    m: Motion, delta: FloatArray, length: FloatArray, radius: FloatArray, limits: MachineLimits
) -> tuple[FloatArray, FloatArray]:
    """Nominal speed (mm/s) and acceleration (mm/s^2) of each move, capped per axis."""
    e_only = length <= 0.0
    dist = np.where(e_only, np.abs(m.e), length)
    with np.errstate(divide="ignore", invalid="ignore"):
        share = np.abs(np.column_stack([delta, m.e])) / dist[:, None]
    share = np.where(e_only[:, None], np.array([0.0, 0.0, 0.0, 1.0]), share)
    share[:, :2] = np.where((m.arc != 0)[:, None], 1.0, share[:, :2])
    xy_speed, xy_accel = limits.max_speed_xy_mm_s, limits.max_accel_xy_mm_s2
    vmax = np.array([xy_speed, xy_speed, limits.max_speed_z_mm_s, limits.max_speed_e_mm_s])
    amax = np.array([xy_accel, xy_accel, limits.max_accel_z_mm_s2, limits.max_accel_e_mm_s2])
    with np.errstate(divide="ignore"):
        speed = np.minimum(m.feed_mm_s, np.min(vmax / share, axis=1))
        accel = np.min(amax / share, axis=1)
    accel = np.where(e_only, np.minimum(accel, limits.max_accel_e_mm_s2), np.minimum(accel, limits.max_accel_xy_mm_s2))
    # A curve cannot be taken faster than its centripetal acceleration allows (Marlin's arc rule).
    speed = np.minimum(speed, np.sqrt(accel * radius))
    return np.maximum(speed, 1e-3), accel


def _junction_caps(
    unit_in: FloatArray, unit_out: FloatArray, length: FloatArray, speed: FloatArray, accel: FloatArray, jd_mm: float
) -> FloatArray:
    """Squared entry-speed limit of each move ((n,) mm^2/s^2), from its corner with the move before."""
    cos_theta = -np.einsum("ij,ij->i", unit_out[:-1], unit_in[1:])
    sin_half = np.sqrt(np.clip(0.5 * (1.0 - cos_theta), 0.0, 1.0))
    a = accel[1:]
    with np.errstate(divide="ignore"):
        caps = np.where(sin_half >= _STRAIGHT_SIN, np.inf, a * jd_mm * sin_half / (1.0 - sin_half))
    theta = np.arccos(np.clip(-cos_theta, -1.0, 1.0))
    small = (length[1:] < _SMALL_SEGMENT_MM) & (cos_theta < -0.7071067812)
    caps = np.where(small, np.minimum(caps, length[1:] * a / np.maximum(theta, _MIN_JUNCTION_THETA)), caps)
    caps = np.minimum(caps, np.minimum(speed[:-1], speed[1:]) ** 2)
    return np.concatenate([[0.0], caps])


def _plan(length: FloatArray, speed: FloatArray, accel: FloatArray, caps: FloatArray) -> FloatArray:
    """Seconds per move from the entry caps, after the forward and backward passes; the last move ends at rest."""
    reach = 2.0 * accel * length
    cap = np.concatenate([caps, [0.0]])
    s = np.concatenate([[0.0], np.cumsum(reach)])
    forward = s + np.minimum.accumulate(cap - s)
    w = np.minimum.accumulate((forward + s)[::-1])[::-1] - s
    return _durations(length, speed, accel, np.clip(w, 0.0, None))


def _durations(length: FloatArray, speed: FloatArray, accel: FloatArray, w: FloatArray) -> FloatArray:
    """Seconds per move ((k,)) from the squared speeds at its k + 1 ends (w, mm^2/s^2)."""
    v0, v1 = np.sqrt(w[:-1]), np.sqrt(w[1:])
    vc = np.maximum(speed, np.maximum(v0, v1))
    d_acc = (vc**2 - w[:-1]) / (2.0 * accel)
    d_dec = (vc**2 - w[1:]) / (2.0 * accel)
    cruise = length - d_acc - d_dec
    trapezoid = (vc - v0) / accel + (vc - v1) / accel + np.maximum(cruise, 0.0) / vc
    peak = np.sqrt(np.maximum(accel * length + 0.5 * (w[:-1] + w[1:]), 0.0))
    triangle = (2.0 * peak - v0 - v1) / accel
    times: FloatArray = np.where(cruise >= 0.0, trapezoid, triangle)
    return times


@dataclass(frozen=True)
class _Moves:
    """The moves of a block that go somewhere or extrude: where they are in the block, and how they can be taken.

    at: (k,) int64 position in the block; dist: (k,) mm (filament length for filament-only moves); speed:
    (k,) mm/s; accel: (k,) mm/s^2; unit_in, unit_out: (k, 4) entry and exit directions in XYZE.
    """

    at: IntArray
    dist: FloatArray
    speed: FloatArray
    accel: FloatArray
    unit_in: FloatArray
    unit_out: FloatArray


def _moves(motion: Motion, limits: MachineLimits) -> _Moves:
    delta = motion.end - motion.start
    length, tangent_in, tangent_out, radius = _arc_geometry(motion, delta)
    length = np.where(np.isfinite(length), length, 0.0)
    idx = np.flatnonzero((length > 1e-9) | (np.abs(motion.e) > 1e-9))
    m = Motion(
        motion.start[idx],
        motion.end[idx],
        motion.e[idx],
        motion.feed_mm_s[idx],
        motion.arc[idx],
        motion.centre[idx],
        motion.layer[idx],
    )
    length, delta, radius = np.where(length[idx] > 1e-9, length[idx], 0.0), delta[idx], radius[idx]
    speed, accel = _nominal(m, delta, length, radius, limits)
    del delta, radius
    e_only = length <= 0.0
    # Filament-only moves (retract, prime) point along a fourth axis: a right angle to every XYZ move.
    unit_in = np.zeros((len(idx), 4))
    unit_out = np.zeros((len(idx), 4))
    unit_in[:, :3] = tangent_in[idx]
    unit_out[:, :3] = tangent_out[idx]
    unit_in[e_only] = unit_out[e_only] = 0.0
    unit_in[e_only, 3] = unit_out[e_only, 3] = np.sign(m.e[e_only])
    dist = np.where(e_only, np.abs(m.e), length)
    return _Moves(idx, dist, speed, accel, unit_in, unit_out)


class MotionPlanner:
    """Plans a program's moves block by block, in execution order, as if they had been planned all at once.

    The forward pass only looks back, so it carries over. The backward pass looks ahead, but only as far as
    it takes to brake from the entry speed to a stop: an entry speed that the pushed moves already limit
    that much is final. The few moves after the last final entry wait for the next block, their first entry
    capped at its final value (the largest feasible speed profile does not change under a cap it meets).
    """

    def __init__(self, limits: MachineLimits) -> None:
        self.limits = limits
        self._last_out: FloatArray | None = None  # (4,) exit direction of the last moving move pushed
        self._last_speed = 0.0
        self._pending = 0  # moves pushed and not yet returned
        self._layers = np.zeros(0, np.int64)  # (pending,) layer of every pending move
        # The pending moving moves: position among the pending moves, distance, speed, accel, entry cap.
        self._at = np.zeros(0, np.int64)
        self._dist = self._speed = self._accel = self._cap = np.zeros(0)

    def push(self, motion: Motion) -> tuple[FloatArray, IntArray]:
        """Durations (s) and layers of the moves that are now final: the oldest pending ones, in order."""
        moves = _moves(motion, self.limits)
        caps = self._entry_caps(moves)
        at = np.concatenate([self._at, self._pending + moves.at])
        dist = np.concatenate([self._dist, moves.dist])
        speed = np.concatenate([self._speed, moves.speed])
        accel = np.concatenate([self._accel, moves.accel])
        cap = np.concatenate([self._cap, caps])
        layers = np.concatenate([self._layers, motion.layer])
        if len(dist) == 0:
            return self._release(len(layers), layers, np.zeros(len(layers)), at, dist, speed, accel, cap)
        s = np.concatenate([[0.0], np.cumsum(2.0 * accel * dist)])
        forward = s + np.minimum.accumulate(np.append(cap, np.inf) - s)
        reach = np.minimum.accumulate((forward + s)[::-1])[::-1]
        # Entries [0, final) brake to a stop before the last pushed move ends: later moves cannot lower them.
        final = int(np.searchsorted(reach[:-1], s[-1], side="right"))
        w = np.clip(reach[:final] - s[:final], 0.0, None)
        done = max(final - 1, 0)
        count = int(at[done])
        times = np.zeros(count)
        times[at[:done]] = _durations(dist[:done], speed[:done], accel[:done], w)
        if final:
            cap[done] = w[done]
        return self._release(count, layers, times, at[done:], dist[done:], speed[done:], accel[done:], cap[done:])

    def finish(self) -> tuple[FloatArray, IntArray]:
        """Durations and layers of every pending move, the last one ending at rest."""
        times = np.zeros(self._pending)
        if len(self._dist):
            times[self._at] = _plan(self._dist, self._speed, self._accel, self._cap)
        empty = np.zeros(0)
        return self._release(self._pending, self._layers, times, np.zeros(0, np.int64), empty, empty, empty, empty)

    def _entry_caps(self, moves: _Moves) -> FloatArray:
        """(k,) squared entry-speed limits of the moving moves; the first one's comes from the last move pushed."""
        if len(moves.dist) == 0:
            return np.zeros(0)
        jd_mm = self.limits.junction_deviation_mm
        caps = _junction_caps(moves.unit_in, moves.unit_out, moves.dist, moves.speed, moves.accel, jd_mm)
        if self._last_out is not None:
            # The corner with the previous block: the same formula on the pair (last move pushed, first move).
            pair_in = np.stack([moves.unit_in[0], moves.unit_in[0]])
            pair_out = np.stack([self._last_out, moves.unit_out[0]])
            pair_speed = np.array([self._last_speed, moves.speed[0]])
            two = np.repeat(moves.dist[:1], 2), np.repeat(moves.accel[:1], 2)
            caps[0] = _junction_caps(pair_in, pair_out, two[0], pair_speed, two[1], jd_mm)[1]
        self._last_out, self._last_speed = moves.unit_out[-1].copy(), float(moves.speed[-1])
        return caps

    def _release(
        self,
        count: int,
        layers: IntArray,
        times: FloatArray,
        at: IntArray,
        dist: FloatArray,
        speed: FloatArray,
        accel: FloatArray,
        cap: FloatArray,
    ) -> tuple[FloatArray, IntArray]:
        """Return the first ``count`` pending moves and keep (copies of) the rest, not whole blocks."""
        self._pending = len(layers) - count
        self._layers = layers[count:].copy()
        self._at = at - count
        self._dist, self._speed, self._accel, self._cap = dist.copy(), speed.copy(), accel.copy(), cap.copy()
        return times, layers[:count]


def move_times_s(motion: Motion, limits: MachineLimits) -> FloatArray:
    """Planned duration of every move ((n,) float64 s); moves that go nowhere and extrude nothing take 0."""
    planner = MotionPlanner(limits)
    times, _ = planner.push(motion)
    rest, _ = planner.finish()
    return np.concatenate([times, rest])


def summarize(
    print_time_s: float, layer_times_s: FloatArray, filament_mm: float, filament_area_mm2: float, density_g_cm3: float
) -> Estimate:
    """The ``Estimate`` of a program lasting ``print_time_s``, ``layer_times_s`` ((layers,) s) of it in each layer."""
    volume = filament_mm * filament_area_mm2
    return Estimate(
        print_time_s=print_time_s,
        filament_mm=filament_mm,
        filament_mm3=volume,
        filament_g=volume / 1000.0 * density_g_cm3,
        layer_times_s=tuple(float(t) for t in layer_times_s),
    )


def format_duration(seconds: float) -> str:
    """PrusaSlicer's duration wording: ``1h 10m 50s``, ``2d 3h 0m 5s``, ``45s``."""
    total = round(seconds)
    days, rest = divmod(total, 86400)
    hours, rest = divmod(rest, 3600)
    minutes, secs = divmod(rest, 60)
    if days:
        return f"{days}d {hours}h {minutes}m {secs}s"
    if hours:
        return f"{hours}h {minutes}m {secs}s"
    if minutes:
        return f"{minutes}m {secs}s"
    return f"{secs}s"
