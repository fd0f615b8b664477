"""Move a skeleton cut back to where the branch beyond it starts being straight.

A skeleton plane goes where the smoothed skeleton has turned past the limit, which at a sharp corner
(a Γ's arm leaving its post) is a branch radius or more past the corner. The straight stretch between
corner and plane then prints in the parent's direction, where its sides slope: every layer needs top
and bottom skin there, and its walls run round the slope. Slid back along its normal for as long as
the solid's section stays the section beyond the plane (the stretch is a prism along the normal), the
plane gives that stretch to the child, whose tool axis runs along its sides: walls only, no skin.
"""

from __future__ import annotations

from collections.abc import Sequence

import manifold3d as mf
import numpy as np

from pentaslice.fiveaxis.frames import frame_rotation
from pentaslice.fiveaxis.types import CutPlane
from pentaslice.geometry.types import FloatArray

STEP_MM = 0.5
"""How far each trial moves the plane back; the last step is refined by bisection."""
REFINE_STEPS = 4
SAME_SHAPE_MM = 0.1
"""Mean distance the section's outline may move (its symmetric difference over its perimeter): facet
and reconstruction noise, well under a line width."""
AXIS_DRIFT = float(np.tan(np.radians(2.0)))
"""The section's centre may drift sideways this much per mm slid: the branch is straight along the normal."""
BACKOFF_MM = 0.5
"""Kept between the slid plane and where the section changed, so the cut never grazes the corner."""
CLEAR_OF_PLANE_MM = 1.0
"""The slid plane stays this far (along its normal) from a cut the component already stands on."""


def _section(solid: mf.Manifold, height: float) -> tuple[mf.CrossSection, float, FloatArray, float]:
    """(section, area, centroid (2,), perimeter) of ``solid`` (already in the plane's frame) at z = ``height``."""
    section = solid.slice(height)
    polygons = section.to_polygons()
    area, moment, perimeter = 0.0, np.zeros(2), 0.0
    for ring in polygons:
        p = np.asarray(ring, dtype=np.float64)
        q = np.roll(p, -1, axis=0)
        cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
        area += cross.sum() / 2.0
        moment += ((p + q) * cross[:, None]).sum(axis=0) / 6.0
        perimeter += float(np.linalg.norm(q - p, axis=1).sum())
    centroid = moment / area if area > 0.0 else np.zeros(2)
    return section, area, centroid, perimeter


def _same_branch(
    reference: tuple[mf.CrossSection, float, FloatArray, float],
    trial: tuple[mf.CrossSection, float, FloatArray, float],
    slid_mm: float,
) -> bool:
    ref, _, ref_centre, ref_perimeter = reference
    section, area, centre, _ = trial
    if area <= 0.0 or ref_perimeter <= 0.0:
        return False
    shift = ref_centre - centre
    if float(np.linalg.norm(shift)) > AXIS_DRIFT * slid_mm + SAME_SHAPE_MM:
        return False
    aligned = section.translate((float(shift[0]), float(shift[1])))
    changed = float((aligned - ref).area() + (ref - aligned).area())
    return changed <= SAME_SHAPE_MM * ref_perimeter


def _reach_mm(plane: CutPlane, before: Sequence[CutPlane]) -> float:
    """How far ``plane`` may slide back before it comes within CLEAR_OF_PLANE_MM of a cut in ``before``."""
    reach = float("inf")
    for q in before:
        along = float(q.normal @ plane.normal)
        ahead = float(q.side(plane.point[None])[0])
        if along > 1e-6 and ahead > 0.0:
            reach = min(reach, ahead / along - CLEAR_OF_PLANE_MM / along)
    return max(reach, 0.0)


def slide_back(plane: CutPlane, solid: mf.Manifold, before: Sequence[CutPlane] = ()) -> CutPlane:
    """``plane`` moved back along its normal as far as ``solid`` (the component it cuts, part
    coordinates) is a straight prism there, never past the cuts in ``before`` (the component's base
    and the planes placed on its branch so far); the plane itself when it cannot move."""
    rotation = frame_rotation(plane.normal)
    frame = solid.transform(np.hstack([rotation, np.zeros((3, 1))]))
    height = float(plane.normal @ plane.point)
    low = float(frame.bounding_box()[2])
    reach = min(_reach_mm(plane, before), height - low)
    reference = _section(frame, height)
    if reference[1] <= 0.0 or reach <= BACKOFF_MM:
        return plane
    good, bad = 0.0, None
    while good + STEP_MM <= reach:
        trial = good + STEP_MM
        if not _same_branch(reference, _section(frame, height - trial), trial):
            bad = trial
            break
        good = trial
    if bad is None:
        good = reach if _same_branch(reference, _section(frame, height - reach), reach) else good
    else:
        for _ in range(REFINE_STEPS):
            middle = (good + bad) / 2.0
            if _same_branch(reference, _section(frame, height - middle), middle):
                good = middle
            else:
                bad = middle
    slid = good - BACKOFF_MM if bad is not None else good
    if slid <= 0.0:
        return plane
    return CutPlane(plane.point - slid * plane.normal, plane.normal, plane.kind, plane.fitted_points, plane.rms_mm)
