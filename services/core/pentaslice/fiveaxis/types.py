"""Values the five-axis segmentation passes between its steps and to the slicing strategy."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from pentaslice.geometry.types import FloatArray

CutKind = Literal["concave", "skeleton"]


def _vector(value: FloatArray, unit: bool) -> FloatArray:
    out = np.array(value, dtype=np.float64).reshape(3)
    if unit:
        norm = float(np.linalg.norm(out))
        if norm <= 0.0:
            raise ValueError("a plane normal must not be the zero vector")
        out = out / norm
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class CutPlane:
    """A segmentation plane: points p with (p - point) . normal > 0 lie on the child's side.

    point: (3,) float64 mm on the plane; normal: (3,) float64 unit vector, pointing from the parent
    component into the child (the child's build direction). kind: what found it, the concave joint
    of two branches or a turn of the skeleton. fitted_points: edge points the plane was fitted to
    (0 for a skeleton plane); rms_mm: their RMS distance from the plane.
    """

    point: FloatArray
    normal: FloatArray
    kind: CutKind
    fitted_points: int = 0
    rms_mm: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _vector(self.point, unit=False))
        object.__setattr__(self, "normal", _vector(self.normal, unit=True))

    @property
    def tilt_rad(self) -> float:
        """The angle of the normal from +Z: the table tilt that turns the child upright."""
        return float(np.arccos(np.clip(self.normal[2], -1.0, 1.0)))

    def tilted_to(self, tilt_rad: float) -> CutPlane:
        """The plane turned about its point, within its normal's vertical plane, to ``tilt_rad`` from +Z."""
        side = self.normal[:2] / max(float(np.hypot(*self.normal[:2])), 1e-12)
        normal = np.array([side[0] * np.sin(tilt_rad), side[1] * np.sin(tilt_rad), np.cos(tilt_rad)])
        return CutPlane(self.point, normal, self.kind, self.fitted_points, self.rms_mm)

    def side(self, points: FloatArray) -> FloatArray:
        """Signed distance (n,) float64 mm of ``points`` ((n, 3) mm) from the plane, > 0 on the child's side."""
        return (np.asarray(points, dtype=np.float64) - self.point) @ self.normal
