"""skin_edge_lines: the line traced under a skin edge that runs over sparse infill."""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import shapely

from pentaslice.stages.paths.skin_edges import skin_edge_lines

W = 0.33


def _rect(x0: float, y0: float, x1: float, y1: float) -> mf.CrossSection:
    return mf.CrossSection([np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])])


def _rippled_top_half(amplitude: float) -> mf.CrossSection:
    """The upper half of a 20 mm square whose lower edge (y = 0) ripples by ``amplitude``, as a scan's does."""
    x = np.linspace(-10.0, 10.0, 81)
    edge = np.stack([x, amplitude * np.where(np.arange(len(x)) % 2, 1.0, -1.0)], axis=1)
    return mf.CrossSection([np.vstack([edge, [[10.0, 10.0], [-10.0, 10.0]]])])


def test_a_rippled_edge_is_traced_straight_from_wall_to_wall() -> None:
    sparse = _rect(-10.0, -10.0, 10.0, 10.0)
    lines = skin_edge_lines([_rippled_top_half(0.15)], [sparse], W, W)
    assert len(lines) == 1
    owner, line = lines[0]
    assert owner == 0
    # straight (the ripple's 0.3 mm is gone), and about half a width inside the skin above
    chord = shapely.LineString(line[[0, -1]])
    assert np.asarray(shapely.distance(shapely.points(line), chord)).max() < 0.02
    assert np.abs(line[:, 1] - 0.5 * W).max() <= W
    # carried on to the sparse region's edge at both ends, where the wall holds it
    ends = shapely.points(line[[0, -1]])
    assert (
        np.asarray(shapely.distance(ends, shapely.LinearRing([[-10, -10], [10, -10], [10, 10], [-10, 10]]))).max()
        < 1e-6
    )


def test_nothing_is_traced_over_the_layers_own_skin_or_outside_its_sparse_region() -> None:
    skin_above = _rect(-10.0, 0.0, 10.0, 10.0)
    # the layer's sparse region stops short of the edge above: the edge rests on this layer's own skin
    assert skin_edge_lines([skin_above], [_rect(-10.0, -10.0, 10.0, -1.0)], W, W) == []
    # two islands: only the one under the edge gets the line
    lines = skin_edge_lines([skin_above], [_rect(20.0, -10.0, 30.0, 10.0), _rect(-10.0, -10.0, 10.0, 10.0)], W, W)
    assert [owner for owner, _ in lines] == [1]
