"""Arc fitting: sampled circles become G2/G3 within the tolerance, and nothing else does."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pentaslice.gcode_reader import read_gcode
from pentaslice.stages.gcode import write_gcode
from pentaslice.stages.gcode.arcs import ArcFit, fit_arcs
from pentaslice.toolpaths import Extrusion, LayerPlan, Role, Toolpaths, Travel
from pentaslice_contracts.profiles import PrinterProfile
from pentaslice_contracts.settings import GcodeSettings

PROFILE = PrinterProfile(name="test")


def _arc_points(
    radius: float, start: float, sweep: float, n: int, noise: float = 0.0, seed: int = 0
) -> np.ndarray:
    """n points on an arc about (125, 125) with radial noise up to ``noise`` mm; sweep < 0 is clockwise."""
    t = start + sweep * np.linspace(0.0, 1.0, n)
    r = radius + np.random.default_rng(seed).uniform(-noise, noise, n)
    return np.column_stack([125 + r * np.cos(t), 125 + r * np.sin(t)])


def _distance_to_polyline(samples: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    t = np.einsum("sij,ij->si", samples[:, None, :] - a[None], ab) / np.einsum("ij,ij->i", ab, ab)
    nearest = a[None] + np.clip(t, 0, 1)[..., None] * ab[None]
    distance: np.ndarray = np.linalg.norm(samples[:, None, :] - nearest, axis=2).min(axis=1)
    return distance


def _check_fit(xy: np.ndarray, fit: ArcFit, tolerance: float) -> None:
    """Every fitted arc stays within the tolerance of the points it replaces, both ways."""
    assert fit.kept[0] == 0 and fit.kept[-1] == len(xy) - 1
    for j in np.flatnonzero(fit.direction != 0):
        first, last = fit.kept[j], fit.kept[j + 1]
        assert last - first >= 3  # at least 4 points
        centre = fit.centre[j]
        replaced = xy[first : last + 1]
        radius = np.linalg.norm(xy[first] - centre)
        assert np.all(np.abs(np.linalg.norm(replaced - centre, axis=1) - radius) <= tolerance + 1e-9)
        a0 = math.atan2(*(xy[first] - centre)[::-1])
        a1 = math.atan2(*(xy[last] - centre)[::-1])
        sweep = ((a1 - a0) * fit.direction[j]) % (2 * math.pi)
        angles = a0 + fit.direction[j] * sweep * np.linspace(0, 1, 400)
        samples = centre + radius * np.column_stack([np.cos(angles), np.sin(angles)])
        assert _distance_to_polyline(samples, replaced).max() <= tolerance + 1e-9


def test_a_sampled_circle_becomes_arcs_within_tolerance() -> None:
    xy = _arc_points(10.0, 0.3, 2 * math.pi, 73)
    fit = fit_arcs(xy, 0.02)
    assert np.count_nonzero(fit.direction) >= 2  # at most half a turn per arc
    assert len(fit.kept) <= 4
    _check_fit(xy, fit, 0.02)


def test_turning_direction_picks_g2_or_g3() -> None:
    ccw = fit_arcs(_arc_points(5.0, 0.0, 2.0, 20), 0.01)
    cw = fit_arcs(_arc_points(5.0, 0.0, -2.0, 20), 0.01)
    assert set(ccw.direction.tolist()) == {1}
    assert set(cw.direction.tolist()) == {-1}


def test_polygons_and_lines_are_not_arcs() -> None:
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10], [0, 0]], dtype=float)  # corners lie on a circle
    assert not fit_arcs(square, 0.05).direction.any()
    line = np.column_stack([np.linspace(0, 50, 30), np.zeros(30)])
    assert not fit_arcs(line, 0.05).direction.any()
    coarse = _arc_points(10.0, 0.0, math.pi, 6)  # chords bulge 0.95 mm inside the circle
    assert not fit_arcs(coarse, 0.05).direction.any()


def test_noise_beyond_the_tolerance_is_not_fitted() -> None:
    xy = _arc_points(20.0, 0.0, 1.5, 40, noise=0.2, seed=3)
    fit = fit_arcs(xy, 0.02)
    _check_fit(xy, fit, 0.02)
    assert np.count_nonzero(fit.direction) < 3


def test_breaks_keep_arcs_within_one_path() -> None:
    xy = _arc_points(10.0, 0.0, math.pi, 30)
    breaks = np.zeros(len(xy) - 1, dtype=bool)
    breaks[14] = True
    fit = fit_arcs(xy, 0.02, breaks)
    assert 14 in fit.kept and 15 in fit.kept
    _check_fit(xy, fit, 0.02)


@settings(max_examples=80, deadline=None)
@given(
    radius=st.floats(0.5, 200.0),
    start=st.floats(-math.pi, math.pi),
    sweep=st.floats(0.2, 2 * math.pi) | st.floats(-2 * math.pi, -0.2),
    n=st.integers(4, 150),
    noise_ratio=st.floats(0.0, 2.0),
    tolerance=st.sampled_from([0.005, 0.02, 0.1]),
    seed=st.integers(0, 1000),
)
def test_every_fitted_arc_is_within_tolerance(
    radius: float, start: float, sweep: float, n: int, noise_ratio: float, tolerance: float, seed: int
) -> None:
    xy = _arc_points(radius, start, sweep, n, noise=noise_ratio * tolerance, seed=seed)
    if np.any(np.linalg.norm(np.diff(xy, axis=0), axis=1) < 1e-6):
        return
    _check_fit(xy, fit_arcs(xy, tolerance), tolerance)


def _circle_toolpaths(layers: int = 3) -> Toolpaths:
    plans = []
    for i in range(layers):
        z = 0.2 * (i + 1)
        ring = np.column_stack([_arc_points(15.0, 0.1 * i, 2 * math.pi, 181), np.full(181, z)])
        wiggle = np.column_stack([_arc_points(8.0, 0.0, -3.0, 50), np.full(50, z)])
        moves = (
            Travel(ring[0], retract=True),
            Extrusion(Role.OUTER_WALL, ring, 0.4, 0.2),
            Travel(wiggle[0], retract=True),
            Extrusion(Role.INNER_WALL, wiggle, 0.4, 0.2),
        )
        plans.append(LayerPlan(i, z, 0.2, moves))
    return Toolpaths(tuple(plans))


def test_arc_fitting_shrinks_gcode_and_keeps_filament_and_shape() -> None:
    toolpaths = _circle_toolpaths()
    lines = write_gcode(toolpaths, GcodeSettings(), PROFILE)
    arcs = write_gcode(toolpaths, GcodeSettings(arc_fitting=True, arc_tolerance_mm=0.02), PROFILE)
    assert "G2 " in arcs.text and "G3 " in arcs.text
    assert "G2 " not in lines.text and "G3 " not in lines.text
    assert len(arcs.text) < 0.2 * len(lines.text)
    read_lines, read_arcs = read_gcode(lines.text), read_gcode(arcs.text, arc_tolerance_mm=0.001)
    assert abs(read_arcs.extruded_mm - read_lines.extruded_mm) <= 0.005 * read_lines.extruded_mm
    assert abs(arcs.estimate.filament_mm - lines.estimate.filament_mm) < 1e-9
    # The flattened arcs stay within the tolerance (plus the 3-decimal rounding) of the original points.
    for plan in toolpaths.layers:
        ends = read_arcs.end[(read_arcs.layer == plan.index) & read_arcs.extruding][:, :2]
        for move in plan.moves:
            if isinstance(move, Extrusion):
                near = _distance_to_polyline(ends, move.points[:, :2])
                on_path = ends[near < 0.5]
                assert len(on_path) > 0
                assert _distance_to_polyline(on_path, move.points[:, :2]).max() <= 0.02 + 0.002
    assert abs(arcs.estimate.print_time_s - lines.estimate.print_time_s) < 0.03 * lines.estimate.print_time_s
