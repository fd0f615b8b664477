"""The stretches of air under overhanging faces, read from rays cast straight up through the part."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.raycast import SortedHits, entry_stretches, overhang_limit
from pentaslice.geometry.types import FloatArray, IntArray


@dataclass(frozen=True)
class Entries:
    """One stretch of air below an overhang per entry.

    ray: (s,) int64 flat ray index (row * columns + column); bottom/top: (s,) float64 mm, from the
    bed or the part's surface below up to the overhang; on_bed: (s,) bool, the stretch starts on the
    bed; normal_z: (s,) float64 z of the overhang face's unit normal (-1 for a flat ceiling).
    """

    ray: IntArray
    bottom: FloatArray
    top: FloatArray
    on_bed: np.ndarray
    normal_z: FloatArray

    def select(self, keep: np.ndarray) -> Entries:
        return Entries(self.ray[keep], self.bottom[keep], self.top[keep], self.on_bed[keep], self.normal_z[keep])


def overhang_entries(hits: SortedHits, face_normal_z: FloatArray, overhang_angle_deg: float) -> Entries:
    """Every stretch of air below a face tilted more than ``overhang_angle_deg`` from vertical.

    The same rule as orientation's support objective (:func:`entry_stretches`, :func:`overhang_limit`):
    the air below an entry reaches down to the previous hit (a leave) or, for a ray's first hit,
    to the bed.
    """
    keep, below, first = entry_stretches(hits, face_normal_z, overhang_limit(overhang_angle_deg))
    ray_of_hit = np.repeat(np.arange(len(hits.rays)), np.diff(hits.starts))
    normal_z = face_normal_z[hits.face[keep]]
    return Entries(hits.rays[ray_of_hit[keep]], below[keep], hits.depth[keep], first[keep], normal_z)


def inside_part(hits: SortedHits, ray: IntArray, z: FloatArray) -> np.ndarray:
    """(q,) bool: is the point at height ``z`` on each ``ray`` inside the part (odd hits below it)?"""
    if len(hits.depth) == 0:
        return np.zeros(len(ray), dtype=bool)
    span = float(hits.depth.max() - hits.grid.bed_mm) + 1.0
    hit_ray = np.repeat(hits.rays, np.diff(hits.starts))
    keys = hit_ray * span + (hits.depth - hits.grid.bed_mm)
    low = np.searchsorted(keys, ray * span - 0.5, side="left")
    high = np.searchsorted(keys, ray * span + (z - hits.grid.bed_mm), side="left")
    return np.asarray((high - low) % 2 == 1)
