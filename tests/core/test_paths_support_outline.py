"""Support outline tracing on a hand-made hatch: which stretches of a ring are traced, and how."""

from __future__ import annotations

import numpy as np

from pentaslice.stages.paths.support_outline import EDGE_SAMPLE_MM, HatchedRegion, traced_edges

SQUARE = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
"""Counter-clockwise from the origin: 40 mm round, sampled every 0.5 mm from (0, 0)."""
REACH = 0.5


def region(ends_mm: list[float], links: tuple[tuple[float, float], ...] = ()) -> HatchedRegion:
    """SQUARE with printed line ends at ``ends_mm`` along it and zigzag connectors (from, to) on it."""
    rows = np.array([[0.0, low, high] for low, high in links]).reshape(-1, 3)
    return HatchedRegion([], [SQUARE], np.zeros(len(ends_mm), dtype=np.int64), np.array(ends_mm), rows, [])


def traced(hatched: HatchedRegion) -> list[tuple[bool, np.ndarray]]:
    return [(p.closed, p.points) for p in traced_edges(hatched, REACH, 0.4, 0.4)]


def test_a_ring_no_line_comes_near_is_traced_whole_with_its_corners_only() -> None:
    assert EDGE_SAMPLE_MM == 0.5
    [(closed, points)] = traced(region([]))
    assert closed
    np.testing.assert_array_equal(points, SQUARE)


def test_a_stretch_from_the_rings_first_sample_is_traced_alone() -> None:
    # Ends every mm from 3 to 39 hold everything but the samples at 0..2 mm (the last sample, at
    # 39.5 mm, is held): one open piece from a sample before to a sample after, not the whole ring.
    [(closed, points)] = traced(region([float(e) for e in range(3, 40)]))
    assert not closed
    np.testing.assert_allclose(points, [[0.0, 0.5], [0.0, 0.0], [2.5, 0.0]])


def test_a_stretch_across_the_rings_start_is_one_piece() -> None:
    # Ends from 3 to 36 mm: the samples from 37 mm round to 2 mm are far, one run across the start.
    [(closed, points)] = traced(region([float(e) for e in range(3, 37)]))
    assert not closed
    np.testing.assert_allclose(points, [[0.0, 3.5], [0.0, 0.0], [2.5, 0.0]])


def test_connectors_hold_the_stretch_they_run_along_also_the_short_way_across_the_start() -> None:
    # Connectors over 5..15 and, across the start, 35..40..2: far are 2.5..4.5 and 15.5..34.5 mm.
    pieces = traced(region([], links=((5.0, 15.0), (35.0, 2.0))))
    assert [closed for closed, _ in pieces] == [False, False]
    (_, first), (_, second) = pieces
    np.testing.assert_allclose(first, [[2.0, 0.0], [5.0, 0.0]])
    np.testing.assert_allclose(second, [[10.0, 5.0], [10.0, 10.0], [0.0, 10.0], [0.0, 5.0]])


def test_stretches_shorter_than_the_minimum_are_dropped() -> None:
    # One far sample at 20 mm: its piece (19.5 to 20.5 mm) is 1 mm long.
    held = [float(e) for e in range(40) if e != 20]
    assert len(traced_edges(region(held), REACH, 0.4, 0.4)) == 1
    assert traced_edges(region(held), REACH, 0.4, 1.5) == []
