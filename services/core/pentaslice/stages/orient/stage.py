"""``choose_orientation``: the build direction of a part, scored on every objective."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from pentaslice.geometry.types import FloatArray, Mesh
from pentaslice.stages.orient.candidates import (
    hull_face_directions,
    ring_around,
    spacing_rad,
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
_REFINE_ROUNDS = 2


def choose_orientation(mesh: Mesh, settings: OrientSettings, layer_height_mm: float = 0.2) -> OrientationResult:
    """Score the uniform directions, the largest hull faces and the input's +Z, refine around the
    best few, and return them ranked (lowest score first among those that can stand).

    Raises MeshError when the part cannot stand in any direction tried, SettingsError for a
    preset that needs a setting not given.
    """
    _check(settings, layer_height_mm)
    facts = mesh_facts(mesh, settings.ray_grid_cells)
    weights = weights_for(settings)
    seeds = np.vstack(
        [
            INPUT_DIRECTION,
            hull_face_directions(facts.hull_normals, facts.hull_areas, settings.hull_faces),
            uniform_directions(settings.directions),
        ]
    )
    directions = without_repeats(seeds)
    scores = evaluate(facts, directions, settings, layer_height_mm, weights)
    if settings.refine:
        scores += _refine(facts, directions, scores, settings, layer_height_mm, weights)
    return _ranked(scores[0], scores, settings)


def score_orientation(
    mesh: Mesh, direction: ArrayLike, settings: OrientSettings, layer_height_mm: float = 0.2
) -> OrientationScore:
    """Every objective of one build direction ((3,) in the input's frame): a user's own choice."""
    _check(settings, layer_height_mm)
    d = np.asarray(direction, dtype=np.float64).reshape(-1)
    if d.shape != (3,) or not np.all(np.isfinite(d)) or float(np.linalg.norm(d)) < 1e-9:
        raise SettingsError(f"a build direction is 3 finite numbers, not all 0; got {d.tolist()}")
    facts = mesh_facts(mesh, settings.ray_grid_cells)
    return evaluate(facts, d[None, :], settings, layer_height_mm, weights_for(settings))[0]


def _check(settings: OrientSettings, layer_height_mm: float) -> None:
    if settings.weights is None and settings.preset == "strongest" and settings.load_direction is None:
        raise SettingsError("orient preset 'strongest' needs orient.load_direction (the direction of the load)")
    if not 0.0 < layer_height_mm <= 10.0:
        raise SettingsError(f"layer height must be in (0, 10] mm, got {layer_height_mm}")


def _refine(
    facts: MeshFacts,
    tried: FloatArray,
    scores: list[OrientationScore],
    settings: OrientSettings,
    layer_height_mm: float,
    weights: dict[str, float],
) -> list[OrientationScore]:
    """Rings of six directions around the best few that can stand, at half the spacing, then a quarter."""
    added: list[OrientationScore] = []
    angle = spacing_rad(settings.directions) / 2.0
    for _ in range(_REFINE_ROUNDS):
        best = [s for s in _order(scores + added, settings) if _stands(s, settings)][:_REFINE_BEST]
        if not best:
            break
        rings = np.vstack([ring_around(s.direction, angle) for s in best])
        fresh = without_repeats(rings, known=tried)
        tried = np.vstack([tried, fresh])
        if len(fresh):
            added += evaluate(facts, fresh, settings, layer_height_mm, weights)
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
            " over its bed contact; add a flat base or a brim-like foot"
        )
    return OrientationResult(best=ranked[0], candidates=tuple(ranked), input_score=input_score)
