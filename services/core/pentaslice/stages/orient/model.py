"""The values ``choose_orientation`` returns."""

from __future__ import annotations

from dataclasses import dataclass

from pentaslice.geometry.types import FloatArray


@dataclass(frozen=True)
class OrientationScore:
    """Every objective of one build direction.

    direction: (3,) float64 unit vector in the input's frame that becomes +Z; rotation: (3, 3)
    float64 turning the part (about its centre) so that it does. support_volume_mm3: ray-cast
    volume between the bed (or the part) and the faces tilted past the overhang angle from
    vertical, the support stage's rule (self-supporting slopes need none). support_contact_mm2:
    area of those faces, not on the bed, summed over every face. build_time_s: layers x per-layer
    overhead + (part + extruded support volume) / volumetric flow. surface_error_mm2: sum of face area x
    |cos| x |sin| of the face's angle to the build direction (the cusp a layer of height h leaves
    is h x that share; flat and vertical faces have none). stability_ratio: signed distance of the
    centre of mass inside the convex hull of the bed contact (and, when supported, of where its
    support stands on the bed) over the radius of a disc of the same area; 0 on the edge, < 0
    outside or when the contact is a point or a line (cannot stand).
    strength_penalty: |load . direction| (0 without a load direction). score: the preset's
    weighted sum of the normalised objectives, lower is better.
    """

    direction: FloatArray
    rotation: FloatArray
    support_volume_mm3: float
    support_contact_mm2: float
    build_height_mm: float
    build_time_s: float
    surface_error_mm2: float
    stability_ratio: float
    strength_penalty: float
    score: float

    def objectives(self) -> dict[str, float | list[float]]:
        """JSON-ready view: the direction and every objective."""
        return {
            "direction": [round(float(c), 6) for c in self.direction],
            "support_volume_mm3": self.support_volume_mm3,
            "support_contact_mm2": self.support_contact_mm2,
            "build_height_mm": self.build_height_mm,
            "build_time_s": self.build_time_s,
            "surface_error_mm2": self.surface_error_mm2,
            "stability_ratio": self.stability_ratio,
            "strength_penalty": self.strength_penalty,
            "score": self.score,
        }


@dataclass(frozen=True)
class OrientationResult:
    """best: the chosen direction; candidates: every direction tried that can stand, best first,
    then those that cannot; input_score: the file's own orientation (+Z), always scored."""

    best: OrientationScore
    candidates: tuple[OrientationScore, ...]
    input_score: OrientationScore
