"""choose_orientation against all 642 uniform directions, on real parts turned at random.

The issue's claim: for featuretype.stl and adis16480.stl, each turned by 10 random rotations, the
chosen orientation needs at most 5 % more support than the best of the 642 uniform directions
scored exhaustively with the same objective, and never more than the input orientation.

Support counts only under faces steeper than the overhang angle, so the least support is often
found with the part on an edge or a corner; such a part stands on its support (supported=True),
and the best of the 642 is taken over the directions the stage accepts: those it can stand in.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pentaslice.geometry.types import Mesh
from pentaslice.stages.load import ModelSource, load_model
from pentaslice.stages.orient import choose_orientation
from pentaslice.stages.orient.candidates import uniform_directions
from pentaslice.stages.orient.objectives import evaluate, mesh_facts
from pentaslice.stages.orient.presets import weights_for
from pentaslice_contracts import LoadSettings, load_profile
from pentaslice_contracts.settings import OrientSettings, SupportSettings

MODELS = ("featuretype.stl", "adis16480.stl")
ROTATIONS = 10
SETTINGS = OrientSettings()  # the default preset, min-support
OVERHANG_DEG = SupportSettings().overhang_angle_deg
LAYER_MM = 0.2


@functools.cache
def _load(path: Path) -> Mesh:
    """Each model loaded once for all its rotations."""
    return load_model([ModelSource(path.name, path.read_bytes())], LoadSettings(), load_profile("generic-3axis")).mesh


@pytest.mark.slow
@pytest.mark.parametrize("turn", range(ROTATIONS))
@pytest.mark.parametrize("name", MODELS)
def test_chosen_support_is_within_5_percent_of_the_best_of_642(models_dir: Path, name: str, turn: int) -> None:
    rotation = Rotation.random(ROTATIONS, random_state=2024).as_matrix()[turn]
    mesh = _load(models_dir / name)
    part = Mesh(mesh.vertices @ rotation.T, mesh.faces)
    result = choose_orientation(part, SETTINGS, LAYER_MM, OVERHANG_DEG, supported=True)
    facts = mesh_facts(part, SETTINGS.ray_grid_cells)
    every = evaluate(facts, uniform_directions(642), SETTINGS, LAYER_MM, weights_for(SETTINGS), OVERHANG_DEG, True)
    # The stage only picks directions the part can stand in (on its bed contact and its support):
    # a part balanced on a corner with no support at all needs none, but falls over.
    standing = [s.support_volume_mm3 for s in every if s.stability_ratio > SETTINGS.min_stability_ratio]
    assert standing, "no uniform direction stands: the comparison would be empty"
    best = min(standing)
    # For near-zero cases: the cast counts support in rays of one cell's cross-section, and one ray
    # a tenth of the part tall (cell^2 x diameter / 10: 4-52 mm^3 here, 0.014-0.027 % of the part's
    # volume) is about its resolution. It only matters where the best needs almost no support.
    slack = facts.cell_mm**2 * facts.diameter_mm / 10
    chosen = result.best.support_volume_mm3
    assert chosen <= 1.05 * best + slack, (chosen, best, np.round(result.best.direction, 4).tolist())
    assert chosen <= result.input_score.support_volume_mm3 + slack
