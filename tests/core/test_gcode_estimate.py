"""Print-time estimate: hand-computed trapezoids, junction speeds, axis limits, and the vectorized planner."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pentaslice.stages.gcode.estimate import (
    Motion,
    MotionPlanner,
    _junction_caps,
    _moves,
    _plan,
    format_duration,
    move_times_s,
)
from pentaslice_contracts.profiles import MachineLimits

LIMITS = MachineLimits()  # 1000 mm/s^2 XY, 200 Z, 5000 E; 500/12/120 mm/s; JD 0.013 mm


def _motion(points: list[tuple[float, float, float]], feed_mm_s: float, e: list[float] | None = None) -> Motion:
    """Lines through ``points`` (the first is where the nozzle starts) at one feedrate."""
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts) - 1
    return Motion(
        start=pts[:-1],
        end=pts[1:],
        e=np.asarray(e if e is not None else [0.0] * n, dtype=np.float64),
        feed_mm_s=np.full(n, feed_mm_s),
        arc=np.zeros(n, dtype=np.int64),
        centre=np.full((n, 2), np.nan),
        layer=np.zeros(n, dtype=np.int64),
    )


def test_a_long_line_is_cruise_plus_acceleration_and_braking() -> None:
    times = move_times_s(_motion([(0, 0, 0), (100, 0, 0)], 50.0), LIMITS)
    # 0 -> 50 mm/s takes 0.05 s over 1.25 mm, braking the same: L / v + v / a.
    assert times.sum() == pytest.approx(100 / 50 + 50 / 1000, rel=1e-9)


def test_a_short_line_never_reaches_its_speed() -> None:
    times = move_times_s(_motion([(0, 0, 0), (1, 0, 0)], 50.0), LIMITS)
    peak = math.sqrt(1000 * 1.0)  # accelerate over half, brake over half
    assert peak < 50
    assert times.sum() == pytest.approx(2 * peak / 1000, rel=1e-9)


def test_collinear_segments_cost_the_same_as_one_line() -> None:
    split = move_times_s(_motion([(0, 0, 0), (30, 0, 0), (60, 0, 0), (100, 0, 0)], 50.0), LIMITS)
    whole = move_times_s(_motion([(0, 0, 0), (100, 0, 0)], 50.0), LIMITS)
    assert split.sum() == pytest.approx(whole.sum(), rel=1e-9)


def test_a_right_angle_slows_to_the_junction_deviation_speed() -> None:
    times = move_times_s(_motion([(0, 0, 0), (50, 0, 0), (50, 50, 0)], 50.0), LIMITS)
    sin_half = math.sqrt(0.5)
    vj = math.sqrt(1000 * 0.013 * sin_half / (1 - sin_half))  # Marlin's formula, ~5.6 mm/s
    a, v, length = 1000.0, 50.0, 50.0
    d_acc, d_dec = v**2 / (2 * a), (v**2 - vj**2) / (2 * a)
    one = v / a + (v - vj) / a + (length - d_acc - d_dec) / v
    assert times.sum() == pytest.approx(2 * one, rel=1e-9)


def test_a_reversal_stops_the_nozzle() -> None:
    times = move_times_s(_motion([(0, 0, 0), (50, 0, 0), (0, 0, 0)], 50.0), LIMITS)
    assert times.sum() == pytest.approx(2 * (50 / 50 + 50 / 1000), rel=1e-9)


def test_z_and_filament_moves_use_their_axis_limits() -> None:
    z_move = move_times_s(_motion([(0, 0, 0), (0, 0, 10)], 150.0), LIMITS)
    assert z_move.sum() == pytest.approx(10 / 12 + 12 / 200, rel=1e-9)
    retract = move_times_s(_motion([(5, 5, 1), (5, 5, 1)], 35.0, e=[-1.0]), LIMITS)
    assert retract.sum() == pytest.approx(1 / 35 + 35 / 5000, rel=1e-9)


def test_moves_that_go_nowhere_take_no_time() -> None:
    times = move_times_s(_motion([(1, 1, 1), (1, 1, 1), (2, 1, 1)], 50.0), LIMITS)
    assert times[0] == 0.0
    assert times[1] > 0.0


def test_an_arc_is_timed_along_its_length() -> None:
    motion = Motion(
        start=np.array([[10.0, 0.0, 0.0]]),
        end=np.array([[0.0, 10.0, 0.0]]),
        e=np.zeros(1),
        feed_mm_s=np.array([50.0]),
        arc=np.array([1]),
        centre=np.array([[0.0, 0.0]]),
        layer=np.zeros(1, dtype=np.int64),
    )
    quarter = 2 * math.pi * 10 / 4
    assert move_times_s(motion, LIMITS).sum() == pytest.approx(quarter / 50 + 50 / 1000, rel=1e-9)
    tight = Motion(
        motion.start / 10, motion.end / 10, motion.e, motion.feed_mm_s, motion.arc, motion.centre, motion.layer
    )
    # r = 1 mm: the centripetal limit sqrt(a r) ~ 31.6 mm/s caps the feedrate; it is reached and held.
    cap, length = math.sqrt(1000 * 1.0), quarter / 10
    assert move_times_s(tight, LIMITS).sum() == pytest.approx(length / cap + cap / 1000, rel=1e-9)


def _plan_by_loops(length: np.ndarray, speed: np.ndarray, accel: np.ndarray, caps: np.ndarray) -> np.ndarray:
    """The textbook planner, one move at a time, to check the prefix-minimum version against."""
    n = len(length)
    w = np.append(np.minimum(caps, speed**2), 0.0)
    w[0] = 0.0
    for i in range(n):
        w[i + 1] = min(w[i + 1], w[i] + 2 * accel[i] * length[i])
    for i in range(n - 1, -1, -1):
        w[i] = min(w[i], w[i + 1] + 2 * accel[i] * length[i])
    out = np.empty(n)
    for i in range(n):
        v0, v1, vc, a, d = math.sqrt(w[i]), math.sqrt(w[i + 1]), speed[i], accel[i], length[i]
        d_acc, d_dec = (vc**2 - v0**2) / (2 * a), (vc**2 - v1**2) / (2 * a)
        if d_acc + d_dec <= d:
            out[i] = (vc - v0) / a + (vc - v1) / a + (d - d_acc - d_dec) / vc
        else:
            peak = math.sqrt(a * d + (v0**2 + v1**2) / 2)
            out[i] = (2 * peak - v0 - v1) / a
    return out


@settings(max_examples=60, deadline=None)
@given(st.integers(min_value=1, max_value=40), st.integers(min_value=0, max_value=2**31))
def test_prefix_minimum_planner_matches_the_loop_planner(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    length = rng.uniform(0.01, 30.0, n)
    speed = rng.uniform(5.0, 150.0, n)
    accel = rng.choice([200.0, 1000.0, 3000.0], n)
    corner = np.minimum(rng.uniform(0.0, 150.0, n - 1) ** 2, np.minimum(speed[1:], speed[:-1]) ** 2)
    caps = np.concatenate([[0.0], corner])
    expected = _plan_by_loops(length, speed, accel, caps)
    assert np.allclose(_plan(length, speed, accel, caps), expected, rtol=1e-9, atol=1e-12)


def _random_motion(rng: np.random.Generator, n: int) -> Motion:
    """Lines of lengths from microns to centimetres, with repeats, reversals, Z moves and filament-only moves."""
    steps = rng.uniform(-1.0, 1.0, (n, 3)) * 10.0 ** rng.uniform(-3.0, 1.5, (n, 1)) * [1.0, 1.0, 0.1]
    steps[rng.random(n) < 0.15] = 0.0
    reverse = rng.random(n) < 0.1
    steps[1:][reverse[1:]] = -steps[:-1][reverse[1:]]
    points = np.concatenate([[[100.0, 100.0, 1.0]], 100.0 + np.cumsum(steps, axis=0)])
    e = np.where(rng.random(n) < 0.2, rng.uniform(-1.0, 1.0, n), 0.0)
    return Motion(
        start=points[:-1], end=points[1:], e=e, feed_mm_s=rng.choice([5.0, 40.0, 150.0, 300.0], n),
        arc=np.zeros(n, dtype=np.int64), centre=np.full((n, 2), np.nan), layer=np.arange(n) // 7,
    )


def _block(motion: Motion, part: slice) -> Motion:
    return Motion(
        motion.start[part], motion.end[part], motion.e[part], motion.feed_mm_s[part], motion.arc[part],
        motion.centre[part], motion.layer[part],
    )


@settings(max_examples=80, deadline=None)
@given(
    st.integers(min_value=1, max_value=80),
    st.integers(min_value=0, max_value=2**31),
    st.lists(st.integers(min_value=0, max_value=25), min_size=1, max_size=10),
)
def test_planning_block_by_block_matches_planning_at_once(n: int, seed: int, sizes: list[int]) -> None:
    motion = _random_motion(np.random.default_rng(seed), n)
    moves = _moves(motion, LIMITS)
    caps = _junction_caps(moves.unit_in, moves.unit_out, moves.dist, moves.speed, moves.accel, 0.013)
    at_once = np.zeros(n)
    at_once[moves.at] = _plan(moves.dist, moves.speed, moves.accel, caps)
    planner = MotionPlanner(LIMITS)
    cuts = [*np.minimum(np.cumsum([0, *sizes]), n).tolist(), n]
    pieces = [planner.push(_block(motion, slice(a, b))) for a, b in itertools.pairwise(cuts)]
    pieces.append(planner.finish())
    times = np.concatenate([t for t, _ in pieces])
    assert np.array_equal(np.concatenate([layers for _, layers in pieces]), motion.layer)
    # Both round differently: the squared speeds are differences of running sums, restarted per block.
    assert np.allclose(times, at_once, rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize(
    ("seconds", "text"),
    [(4250.2, "1h 10m 50s"), (45.4, "45s"), (61, "1m 1s"), (3600, "1h 0m 0s"), (90061, "1d 1h 1m 1s")],
)
def test_duration_is_worded_like_prusaslicer(seconds: float, text: str) -> None:
    assert format_duration(seconds) == text
