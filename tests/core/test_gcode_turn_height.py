"""turn_heights_mm: the least lift that keeps the nozzle body clear through a table turn and the travel after it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pentaslice.kinematics import TableAC
from pentaslice.stages.gcode.turn_height import Turn, sphere_height_mm, turn_heights_mm
from pentaslice.toolpaths import Extrusion, LayerPlan, Role, Toolpaths
from pentaslice_contracts.profiles import load_profile

PROFILE = load_profile("five-axis-ac")
KINEMATICS = TableAC.from_profile(PROFILE)
BODY = PROFILE.nozzle_body
UP = np.array([0.0, 0.0, 1.0])


def _post(height_mm: float, at: tuple[float, float] = (100.0, 100.0), side_mm: float = 2.0) -> Toolpaths:
    """A square post ``side_mm`` wide, printed upright in 0.2 mm layers."""
    x, y = at
    h = side_mm / 2
    layers = []
    for i in range(round(height_mm / 0.2)):
        z = 0.2 * (i + 1)
        ring = np.array([[x - h, y - h, z], [x + h, y - h, z], [x + h, y + h, z], [x - h, y + h, z], [x - h, y - h, z]])
        layers.append(LayerPlan(i, z, 0.2, (Extrusion(Role.OUTER_WALL, ring, 0.4, 0.2),), 0, UP))
    return Toolpaths(tuple(layers))


def test_the_highest_pose_inside_a_turn_counts_not_just_its_ends() -> None:
    """A 30 mm post on the A axis, the nozzle above it: tilted 40 degrees either way its top is 23 mm
    up, but upright, half-way through the turn, it is 30 mm up, right under the tip."""
    post = _post(30.0)
    tip = np.array([100.0, 100.0, 24.0])
    turn = Turn((40.0, 0.0), (-40.0, 0.0), tip, tip, len(post.layers))
    [height] = turn_heights_mm(post, KINEMATICS, BODY, [turn], 5.0)
    assert height >= 30.0 + 5.0
    assert height < 30.0 + 5.0 + 4.0  # the sampling's margins are a few mm, not the sphere's 65 mm
    assert sphere_height_mm(post, KINEMATICS, 5.0) == pytest.approx(65.0)


def test_the_travel_after_the_turn_clears_what_it_passes_over() -> None:
    """No turn at all, but the travel from one side of a 30 mm post to the other goes over it."""
    post = _post(30.0)
    turn = Turn((0.0, 0.0), (0.0, 0.0), np.array([60.0, 100.0, 1.0]), np.array([140.0, 100.0, 1.0]), len(post.layers))
    [over] = turn_heights_mm(post, KINEMATICS, BODY, [turn], 5.0)
    assert over >= 30.0 + 5.0
    # 40 mm from the post only the flat table is under the body: the lift and the sampling's margin.
    beside = Turn((0.0, 0.0), (0.0, 0.0), np.array([60.0, 140.0, 1.0]), np.array([140.0, 140.0, 1.0]), 150)
    [clear] = turn_heights_mm(post, KINEMATICS, BODY, [beside], 5.0)
    assert 1.0 + 5.0 <= clear < 1.0 + 5.0 + 3.0


def test_only_what_is_printed_before_the_turn_counts() -> None:
    post = _post(30.0)
    tip = np.array([100.0, 100.0, 6.2])
    early, late = (Turn((0.0, 0.0), (30.0, 0.0), tip, tip, layers) for layers in (30, 150))
    low, high = turn_heights_mm(post, KINEMATICS, BODY, [early, late], 5.0)
    assert low < 6.0 + 5.0 + 4.0 and high >= 30.0 * math.cos(math.radians(30.0)) + 5.0


def test_the_tilted_table_rises_under_the_carriage() -> None:
    """Nothing printed: turning the empty table to 60 degrees lifts its edge under the carriage's 25 mm."""
    empty = Toolpaths(())
    tip = np.array([100.0, 100.0, 0.2])
    [height] = turn_heights_mm(empty, KINEMATICS, BODY, [Turn((0.0, 0.0), (60.0, 0.0), tip, tip, 0)], 5.0)
    # Table points 25 mm out horizontally are 25 tan 60 = 43 mm up; the carriage's bottom is 8 mm above the tip.
    assert height == pytest.approx(25.0 * math.tan(math.radians(60.0)) - 8.0 + 5.0, abs=6.0)
    assert height > 25.0 * math.tan(math.radians(60.0)) - 8.0 + 5.0
