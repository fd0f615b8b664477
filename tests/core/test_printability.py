"""The printability and contact-area helpers (tests/printability.py) on small synthetic G-code."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np
import pytest
from numpy.typing import NDArray
from printability import check_printability, contact_area, estimate_layer_height, printed_layers, support_filament_mm

from pentaslice.gcode_reader import GcodeMoves, read_gcode

FloatArray = NDArray[np.float64]
Point = tuple[float, float]
Path2 = tuple[str, Sequence[Point]]
"""(role, polyline) extruded in one go"""

E_PER_MM = 0.0333  # 0.4 x 0.2 mm lines of 1.75 mm filament


def gcode(layers: Sequence[tuple[float, Sequence[Path2]]]) -> GcodeMoves:
    """Moves of a G-code printing, per (z, paths) layer, each path after a travel to its start."""
    lines = ["M83", "G90"]
    for number, (z, paths) in enumerate(layers):
        lines += [f";LAYER:{number}", f"G0 Z{z:.3f}"]
        for role, points in paths:
            lines += [f"G0 X{points[0][0]:.3f} Y{points[0][1]:.3f}", f";TYPE:{role}"]
            for (x0, y0), (x1, y1) in itertools.pairwise(points):
                length = math.hypot(x1 - x0, y1 - y0)
                lines.append(f"G1 X{x1:.3f} Y{y1:.3f} E{length * E_PER_MM:.5f}")
    return read_gcode("\n".join(lines) + "\n")


def block(x0: float, y0: float, x1: float, y1: float, role: str = "FILL") -> list[Path2]:
    """A solid rectangle: its outline and lines along X 0.4 mm apart."""
    outline = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
    fill = []
    y = y0 + 0.4
    while y < y1 - 0.2:
        fill.append((role, [(x0 + 0.4, y), (x1 - 0.4, y)]))
        y += 0.4
    return [("WALL-OUTER", outline), *fill]


def support_lines(x0: float, x1: float, spacing: float, y0: float = 0.0, y1: float = 10.0) -> list[Path2]:
    """Support lines along Y from x0 to x1, ``spacing`` apart."""
    count = round((x1 - x0) / spacing)
    return [("SUPPORT", [(x0 + k * spacing, y0), (x0 + k * spacing, y1)]) for k in range(count + 1)]


def z(layer: int) -> float:
    return round(0.2 * (layer + 1), 3)


def test_a_tower_is_printable() -> None:
    result = check_printability(gcode([(z(k), block(0, 0, 10, 10)) for k in range(10)]))
    assert result.ok, result.summary()
    assert result.layers == 10 and result.samples > 1000
    assert result.layer_height_mm == pytest.approx(0.2)
    assert result.path_mm == pytest.approx(10 * sum(_length(p) for _, p in block(0, 0, 10, 10)), rel=1e-9)


def test_a_ledge_in_the_air_fails_and_says_where() -> None:
    tower = [(z(k), block(0, 0, 10, 10)) for k in range(5)]
    ledge = [(z(k), block(0, 0, 20, 10)) for k in range(5, 8)]
    result = check_printability(gcode(tower + ledge))
    assert not result.ok
    # the ledge's first layer alone hangs in the air: the next ones rest on it
    assert result.problem_layers == 1
    worst = result.worst[0]
    assert worst.index == 5 and worst.z_mm == pytest.approx(1.2)
    # x > 10 + 1.5 mm (max distance) + 0.2 (half width) is in the air: 24 fill lines to x = 19.6 and the
    # outline's three sides there; each of the 27 ends is known to half a sample step
    assert result.unsupported_mm == pytest.approx(24 * 7.9 + 8.3 + 10 + 8.3, abs=27 * 0.25)
    assert worst.point[0] > 11.7
    assert set(result.roles) == {"FILL", "WALL-OUTER"}
    assert "layer 5" in result.summary()


def _bridge(pieces: Sequence[float]) -> GcodeMoves:
    """Two 4 mm towers whose outer lines are 6 mm apart (x 0..4 and 10..14), then a layer of lines across."""
    towers = [(z(k), block(0, 0, 4, 10) + block(10, 0, 14, 10)) for k in range(5)]
    deck: list[Path2] = []
    for k in range(25):
        y = 0.4 * k
        xs = [0.0, *pieces, 14.0]
        deck.append(("BRIDGE", [(x, y) for x in xs]))  # one straight run, in one or several segments
    return gcode([*towers, (z(5), deck)])


@pytest.mark.parametrize("pieces", [(), (5.0, 9.0)], ids=["one segment", "collinear segments"])
def test_a_6mm_bridge_passes_with_bridge_max_10_and_fails_with_3(pieces: Sequence[float]) -> None:
    moves = _bridge(pieces)
    allowed = check_printability(moves, bridge_max_mm=10.0)
    assert allowed.ok, allowed.summary()
    assert allowed.bridged_mm == pytest.approx(25 * 2.5, abs=25 * 0.5)  # x in (5.7, 8.3) of each line
    refused = check_printability(moves, bridge_max_mm=3.0)
    assert not refused.ok
    assert refused.unsupported_mm == pytest.approx(allowed.bridged_mm)
    assert refused.roles == {"BRIDGE": pytest.approx(refused.unsupported_mm)}


@pytest.mark.parametrize(("gap", "bridged"), [(10.0, True), (10.2, False)])
def test_a_bridge_is_measured_edge_to_edge_not_sample_to_sample(gap: float, bridged: bool) -> None:
    """Towers whose footprints (lines 0.4 mm wide) are ``gap`` apart: a 10 mm span is a 10 mm bridge, though
    the last samples on the towers' footprints lie up to a sample step (0.5 mm) farther apart."""
    right = 4.0 + gap + 0.4  # the outline's centre line: half a width inside the footprint's edge
    towers = [(z(k), block(0, 0, 4, 10) + block(right, 0, right + 4, 10)) for k in range(5)]
    deck: list[Path2] = [("BRIDGE", [(0.0, 0.4 * k), (right + 4, 0.4 * k)]) for k in range(25)]
    result = check_printability(gcode([*towers, (z(5), deck)]), bridge_max_mm=10.0)
    assert result.ok is bridged, result.summary()
    # in the air: farther than the 1.5 mm a layer may reach out plus half a width from either tower
    assert (result.bridged_mm > 0.9 * 25 * (gap - 2 * 1.7)) is bridged


def test_a_bend_is_no_bridge() -> None:
    """Lines across the gap that turn halfway are not one straight run: not a bridge, whatever its length."""
    towers = [(z(k), block(0, 0, 4, 10) + block(10, 0, 14, 10)) for k in range(5)]
    deck: list[Path2] = [("BRIDGE", [(0.0, 0.4 * k), (7.0, 0.4 * k + 1.0), (14.0, 0.4 * k)]) for k in range(20)]
    result = check_printability(gcode([*towers, (z(5), deck)]), bridge_max_mm=10.0)
    assert not result.ok


def _over_support(spacing: float, empty_layers: int = 1) -> GcodeMoves:
    """Support lines ``spacing`` apart for 5 layers, ``empty_layers`` skipped (the Z gap), then a 10 mm block."""
    support = [(z(k), support_lines(0.0, 10.0, spacing)) for k in range(5)]
    part = [(z(k), block(0, 0, 10, 10)) for k in range(5 + empty_layers, 7 + empty_layers)]
    return gcode(support + part)


def test_a_layer_over_support_lines_2_5mm_apart_passes() -> None:
    result = check_printability(_over_support(2.5))
    assert result.ok, result.summary()


def test_support_lines_too_far_apart_or_too_far_below_fail() -> None:
    sparse = check_printability(_over_support(5.0))  # 2.3 mm from the nearest line's edge midway
    assert not sparse.ok and sparse.worst[0].z_mm == pytest.approx(1.4)
    low = check_printability(_over_support(2.5, empty_layers=2))  # 0.4 mm of air under the part
    assert not low.ok and low.worst[0].z_mm == pytest.approx(1.6) and low.problem_layers == 1
    # all of the part's first layer hangs: nothing within its Z window
    assert low.unsupported_mm == pytest.approx(sum(_length(p) for _, p in block(0, 0, 10, 10)))


def test_the_fast_cell_test_agrees_with_brute_force() -> None:
    """Random scribbles: the unsupported samples are exactly those farther than 1.7 mm (1.5 + half a width)
    from every centre line of the layers in the window below, by brute force."""
    rng = np.random.default_rng(7)
    layers = []
    for k in range(6):
        starts = rng.uniform(0, 30, (40, 2))
        ends = starts + rng.normal(0, 3, (40, 2))
        layers.append((z(k), [("FILL", [tuple(a), tuple(b)]) for a, b in zip(starts, ends, strict=True)]))
    moves = gcode(layers)
    result = check_printability(moves, bridge_max_mm=0.0)
    printed = printed_layers(moves)
    expected = 0
    for k in range(2, 6):  # the first two layers rest on the bed
        # the samples check_printability takes: both ends and at most 0.5 mm apart
        a, b = printed[k].start, printed[k].end
        pieces = np.maximum(1, np.ceil(np.hypot(*(b - a).T) / 0.5)).astype(int)
        points = np.concatenate(
            [a[i] + np.linspace(0, 1, n + 1)[:, None] * (b[i] - a[i]) for i, n in enumerate(pieces)]
        )
        below = [printed[j] for j in range(max(0, k - 2), k)]  # z - 0.45 mm .. z: the two layers below
        near = np.zeros(len(points), dtype=bool)
        for layer in below:
            near |= _distance(points, layer.start, layer.end).min(axis=1) <= 1.7
        expected += int((~near).sum())
    assert expected > 50  # the case has samples in the air to find
    assert result.unsupported_samples == expected


def _distance(points: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """(p, k) distances from points to segments a-b."""
    ab = b - a
    t = np.clip(np.einsum("pkj,kj->pk", points[:, None, :] - a[None], ab) / np.einsum("kj,kj->k", ab, ab), 0, 1)
    closest = a[None] + t[..., None] * ab[None]
    out: FloatArray = np.linalg.norm(points[:, None, :] - closest, axis=2)
    return out


def test_part_distance_is_stricter_over_the_part_only() -> None:
    """A 1 mm step per layer: fine at the default 1.5 mm, in the air at 0.5 mm (from the third layer: the
    second rests on the bed); support lines keep 1.5 mm."""
    steps = gcode([(z(k), block(0, 0, 10 + k, 10)) for k in range(5)])
    assert check_printability(steps).ok
    strict = check_printability(steps, part_distance_mm=0.5)
    assert not strict.ok and strict.problem_layers == 3
    assert check_printability(_over_support(2.5), part_distance_mm=0.5).ok


def test_contact_area_is_the_support_top_under_the_part() -> None:
    moves = _over_support(2.5)
    contact = contact_area(moves)
    # 5 lines, 10 mm x 0.4 mm plus two round caps each (coarse polygons: a little under pi r^2)
    expected = 5 * (10 * 0.4 + 3.14159 * 0.2**2)
    assert contact.area_mm2 == pytest.approx(expected, rel=0.02)
    # the lower support layers are printed again by the layer above: only the top layer is top
    assert contact.support_top_mm2 == pytest.approx(contact.area_mm2, rel=1e-6)
    assert [layer[0] for layer in contact.layers] == [4]
    assert contact.by_dz == {0.4: pytest.approx(contact.area_mm2)}


def test_contact_area_counts_only_part_within_the_z_gap() -> None:
    far = contact_area(_over_support(2.5, empty_layers=2))  # the part starts 0.6 mm above the support top
    assert far.area_mm2 == 0.0
    assert far.reach_area_mm2 == pytest.approx(5 * (10 * 0.4 + 3.14159 * 0.2**2), rel=0.02)
    assert list(far.by_dz) == [0.6]


def test_contact_area_of_support_beside_the_part_is_zero() -> None:
    support = [(z(k), support_lines(20.0, 30.0, 2.5)) for k in range(5)]
    part = [(z(k), block(0, 0, 10, 10)) for k in range(8)]
    moves = gcode([(zz, paths + next((p for zp, p in support if zp == zz), [])) for zz, paths in part])
    contact = contact_area(moves)
    assert contact.area_mm2 == 0.0 and contact.support_top_mm2 > 20.0


def test_support_filament_and_layer_height() -> None:
    moves = _over_support(2.5)
    assert support_filament_mm(moves) == pytest.approx(5 * 5 * 10 * E_PER_MM, rel=1e-3)
    # support printed at heights of its own between the part's layers (PrusaSlicer) keeps the part's step
    heights = sorted([z(k) for k in range(10)] + [0.499, 0.797, 1.096])
    mixed = gcode([(zz, block(0, 0, 5, 5)) for zz in heights])
    assert estimate_layer_height(printed_layers(mixed)) == pytest.approx(0.2)


def _length(points: Sequence[Point]) -> float:
    return sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(points))


def test_the_second_layer_rests_on_the_bed_as_on_support_a_z_gap_below() -> None:
    """A ledge from the second layer on: the bed is 0.2 mm under it, as the support's top is under a part
    layer z_gap above it; a ledge from the third layer on hangs."""
    for start, ok in ((1, True), (2, False)):
        tower = [(z(k), block(0, 0, 10, 10)) for k in range(start)]
        ledge = [(z(k), block(0, 0, 20, 10)) for k in range(start, start + 3)]
        result = check_printability(gcode(tower + ledge))
        assert result.ok == ok, result.summary()
        if not ok:
            assert result.worst[0].index == 2
