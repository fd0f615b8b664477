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
    """Seconds per move from the entry caps, after the forward and backward passes."""
    reach = 2.0 * accel * length
    cap = np.concatenate([caps, [0.0]])
    s = np.concatenate([[0.0], np.cumsum(reach)])
    forward = s + np.minimum.accumulate(cap - s)
    w = np.minimum.accumulate((forward + s)[::-1])[::-1] - s
    w = np.clip(w, 0.0, None)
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


def move_times_s(motion: Motion, limits: MachineLimits) -> FloatArray:
    """Planned duration of every move ((n,) float64 s); moves that go nowhere and extrude nothing take 0."""
    delta = motion.end - motion.start
    length, tangent_in, tangent_out, radius = _arc_geometry(motion, delta)
    length = np.where(np.isfinite(length), length, 0.0)
    moving = (length > 1e-9) | (np.abs(motion.e) > 1e-9)
    times = np.zeros(len(length))
    if not moving.any():
        return times
    idx = np.flatnonzero(moving)
    m = Motion(
        motion.start[idx], motion.end[idx], motion.e[idx], motion.feed_mm_s[idx], motion.arc[idx],
        motion.centre[idx], motion.layer[idx],
    )
    length, delta, radius = np.where(length[idx] > 1e-9, length[idx], 0.0), delta[idx], radius[idx]
    speed, accel = _nominal(m, delta, length, radius, limits)
    e_only = length <= 0.0
    # Filament-only moves (retract, prime) point along a fourth axis: a right angle to every XYZ move.
    pad = np.zeros((len(idx), 1))
    unit_in = np.where(e_only[:, None], [0, 0, 0, 1.0], np.hstack([tangent_in[idx], pad]))
    unit_out = np.where(e_only[:, None], [0, 0, 0, 1.0], np.hstack([tangent_out[idx], pad]))
    unit_in[e_only, 3] = unit_out[e_only, 3] = np.sign(m.e[e_only])
    dist = np.where(e_only, np.abs(m.e), length)
    caps = _junction_caps(unit_in, unit_out, dist, speed, accel, limits.junction_deviation_mm)
    times[idx] = _plan(dist, speed, accel, caps)
    return times


def summarize(
    times_s: FloatArray, layer: IntArray, layer_count: int, filament_mm: float, filament_area_mm2: float,
    density_g_cm3: float,
) -> Estimate:
    """The ``Estimate`` of moves lasting ``times_s`` ((n,) s) on ``layer`` ((n,) int64, -1 outside layers)."""
    inside = (layer >= 0) & (layer < layer_count)
    per_layer = np.bincount(layer[inside], weights=times_s[inside], minlength=layer_count)
    volume = filament_mm * filament_area_mm2
    return Estimate(
        print_time_s=float(times_s.sum()),
        filament_mm=filament_mm,
        filament_mm3=volume,
        filament_g=volume / 1000.0 * density_g_cm3,
        layer_times_s=tuple(float(t) for t in per_layer[:layer_count]),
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
