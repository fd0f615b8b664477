"""``choose_orientation``: the build direction of a part, scored on every objective."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from pentaslice.geometry.types import FloatArray, Mesh
from pentaslice.stages.orient.candidates import (
    hull_face_directions,
    ring_around,
    snapped_to_cones,
    spacing_rad,
    threshold_cones,
    threshold_directions,
    uniform_directions,
    without_repeats,
)
from pentaslice.stages.orient.model import OrientationResult, OrientationScore
from pentaslice.stages.orient.objectives import MeshFacts, evaluate, mesh_facts
from pentaslice.stages.orient.presets import weights_for
from pentaslice_contracts.errors import MeshError, SettingsError
from pentaslice_contracts.settings import OrientSettings

INPUT_DIRECTION = np.array([0.0, 0.0, 1.0])
_REFINE_BEST = 3
_REFINE_ROUNDS = 3
_REFINE_FALLEN = 2
_SLOPE_MARGIN = 1e-4
"""Threshold candidates tilt faces this much (in n . d, ~0.01 degree) less than the overhang angle,
so that they are self-supporting whatever the rounding."""
_CONE_FACE_SHARE = 0.02
"""Flat faces of at least this share of the surface get threshold-cone candidates."""
_CONE_STEPS = 12
"""Directions around each such face's threshold cone (30 degrees apart; refinement turns others onto it)."""


@dataclass(frozen=True)
class _Search:
    """What scoring a batch of directions needs."""

    facts: MeshFacts
    settings: OrientSettings
    layer_height_mm: float
    weights: dict[str, float]
    overhang_angle_deg: float
    supported: bool

    @property
    def slope_dot(self) -> float:
        """``n . d`` of the steepest self-supporting slope (a hair inside the threshold)."""
        return -float(np.sin(np.radians(self.overhang_angle_deg))) + _SLOPE_MARGIN

    @property
    def cone_normals(self) -> FloatArray:
        """(c, 3) normals of the flat faces large enough to be worth tilting onto the threshold."""
        large = self.facts.flat_areas >= _CONE_FACE_SHARE * self.facts.surface_mm2
        return self.facts.flat_normals[large]

    def score(self, directions: FloatArray) -> list[OrientationScore]:
        return evaluate(
            self.facts,
            directions,
            self.settings,
            self.layer_height_mm,
            self.weights,
            self.overhang_angle_deg,
            self.supported,
        )


def choose_orientation(
    mesh: Mesh,
    settings: OrientSettings,
    layer_height_mm: float = 0.2,
    overhang_angle_deg: float = 45.0,
    supported: bool = False,
) -> OrientationResult:
    """Score the uniform directions, the largest hull faces, the input's +Z and the directions that
    tilt large flat faces just onto the overhang threshold, refine around the best few, and return
    them ranked (lowest score first among those that can stand).

    overhang_angle_deg: support.overhang_angle_deg, the support stage's threshold (slopes less
    steep need no support). supported: support will be built, so the part also stands on it (on
    an edge or a corner with support around it); else it must stand on its own bed contact.

    Raises MeshError when the part cannot stand in any direction tried, SettingsError for a
    preset that needs a setting not given.
    """
    _check(settings, layer_height_mm)
    facts = mesh_facts(mesh, settings.ray_grid_cells)
    search = _Search(facts, settings, layer_height_mm, weights_for(settings), overhang_angle_deg, supported)
    # Support drops where a large face stops being an overhang, so the least support is often
    # found with large faces just at the threshold: thin sets of directions that the uniform
    # ones would only hit by chance.
    seeds = np.vstack(
        [
            INPUT_DIRECTION,
            hull_face_directions(facts.hull_normals, facts.hull_areas, settings.hull_faces),
            uniform_directions(settings.directions),
            threshold_directions(search.cone_normals, search.slope_dot),
            threshold_cones(search.cone_normals, search.slope_dot, _CONE_STEPS),
        ]
    )
    directions = without_repeats(seeds)
    scores = search.score(directions)
    if settings.refine:
        scores += _refine(search, directions, scores)
    return _ranked(scores[0], scores, settings)


def score_orientation(
    mesh: Mesh,
    direction: ArrayLike,
    settings: OrientSettings,
    layer_height_mm: float = 0.2,
    overhang_angle_deg: float = 45.0,
    supported: bool = False,
) -> OrientationScore:
    """Every objective of one build direction ((3,) in the input's frame): a user's own choice.

    overhang_angle_deg and supported as for :func:`choose_orientation`.
    """
    _check(settings, layer_height_mm)
    d = np.asarray(direction, dtype=np.float64).reshape(-1)
    if d.shape != (3,) or not np.all(np.isfinite(d)) or float(np.linalg.norm(d)) < 1e-9:
        raise SettingsError(f"a build direction is 3 finite numbers, not all 0; got {d.tolist()}")
    facts = mesh_facts(mesh, settings.ray_grid_cells)
    search = _Search(facts, settings, layer_height_mm, weights_for(settings), overhang_angle_deg, supported)
    return search.score(d[None, :])[0]


def _check(settings: OrientSettings, layer_height_mm: float) -> None:
    if settings.weights is None and settings.preset == "strongest" and settings.load_direction is None:
        raise SettingsError("orient preset 'strongest' needs orient.load_direction (the direction of the load)")
    if not 0.0 < layer_height_mm <= 10.0:
        raise SettingsError(f"layer height must be in (0, 10] mm, got {layer_height_mm}")


def _refine(search: _Search, tried: FloatArray, scores: list[OrientationScore]) -> list[OrientationScore]:
    """Rings of six directions around the best few, at half the spacing, then a quarter, an
    eighth; each also turned onto the threshold cone of a large face it makes slightly too steep.

    The best few are those that can stand and, when supported, the best that cannot: a part
    balanced on a corner needs little support, and a direction a little further over may need
    only enough to stand on.
    """
    settings = search.settings
    added: list[OrientationScore] = []
    angle = spacing_rad(settings.directions) / 2.0
    for _ in range(_REFINE_ROUNDS):
        ranked = _order(scores + added, settings)
        best = [s for s in ranked if _stands(s, settings)][:_REFINE_BEST]
        if search.supported:
            best += [s for s in ranked if not _stands(s, settings)][:_REFINE_FALLEN]
        if not best:
            break
        rings = np.vstack([ring_around(s.direction, angle) for s in best])
        near = np.vstack([rings, [s.direction for s in best]])
        snapped = snapped_to_cones(near, search.cone_normals, search.slope_dot, reach=float(np.sin(angle)))
        fresh = without_repeats(np.vstack([rings, snapped]), known=tried)
        tried = np.vstack([tried, fresh])
        if len(fresh):
            added += search.score(fresh)
        angle /= 2.0
    return added


def _stands(score: OrientationScore, settings: OrientSettings) -> bool:
    return score.stability_ratio > settings.min_stability_ratio


def _order(scores: list[OrientationScore], settings: OrientSettings) -> list[OrientationScore]:
    return sorted(scores, key=lambda s: (not _stands(s, settings), s.score))


def _ranked(
    input_score: OrientationScore, scores: list[OrientationScore], settings: OrientSettings
) -> OrientationResult:
    ranked = _order(scores, settings)
    if not _stands(ranked[0], settings):
        raise MeshError(
            f"the part cannot stand in any of the {len(ranked)} directions tried: its centre of mass is never"
            " over what it rests on; add a flat base or a brim-like foot"
        )
    return OrientationResult(best=ranked[0], candidates=tuple(ranked), input_score=input_score)
