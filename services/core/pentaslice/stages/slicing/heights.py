"""Where the layers are: uniform heights after a first layer, or adaptive to the surface slope."""

from __future__ import annotations

import math

import numpy as np

from pentaslice.geometry.types import FloatArray, Mesh
from pentaslice_contracts import SliceSettings

# Faces this close to horizontal are flat tops and bottoms: they make no staircase, so they must
# not force thin layers (PrusaSlicer's adaptive slicing ignores them the same way).
_FLAT_NZ = 0.999
_EPS = 1e-9


def layer_tops(mesh: Mesh, settings: SliceSettings) -> FloatArray:
    """(n,) float64 mm: the top z of every layer, from the first layer to the model's top."""
    height = float(mesh.bounds[1, 2])
    if settings.adaptive_layers:
        return _adaptive_tops(mesh, settings, height)
    return uniform_tops(height, settings.first_layer_height_mm, settings.layer_height_mm)


def uniform_tops(height_mm: float, first_mm: float, layer_mm: float) -> FloatArray:
    """First layer, then as many uniform layers as it takes to reach ``height_mm``.

    The count is 1 + ceil((height - first) / layer): ceil(height / layer) when first == layer.
    """
    if height_mm <= first_mm + _EPS:
        return np.array([first_mm])
    rest = math.ceil((height_mm - first_mm) / layer_mm - 1e-6)
    return first_mm + layer_mm * np.arange(0, rest + 1, dtype=np.float64)


def _slope_limits(mesh: Mesh, settings: SliceSettings, bin_mm: float, bins: int) -> FloatArray:
    """(bins,) float64 mm: the thickest layer each z bin allows, from the cusp-height bound."""
    tri = mesh.triangles
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    lengths = np.linalg.norm(normals, axis=1)
    ok = lengths > 0
    nz = np.zeros(len(tri))
    nz[ok] = np.abs(normals[ok, 2]) / lengths[ok]
    sloped = (nz > _EPS) & (nz < _FLAT_NZ)
    cusp_limit = settings.adaptive_cusp_height_mm / np.maximum(nz[sloped], _EPS)
    allowed = np.minimum(cusp_limit, settings.adaptive_max_height_mm)
    zmin = tri[sloped, :, 2].min(axis=1)
    zmax = tri[sloped, :, 2].max(axis=1)
    first = np.clip((zmin / bin_mm).astype(np.int64), 0, bins - 1)
    last = np.clip((zmax / bin_mm).astype(np.int64), 0, bins - 1)
    limits = np.full(bins, settings.adaptive_max_height_mm)
    counts = last - first + 1
    face_of = np.repeat(np.arange(len(first)), counts)
    starts = np.cumsum(counts) - counts
    bin_of = first[face_of] + (np.arange(len(face_of)) - starts[face_of])
    np.minimum.at(limits, bin_of, allowed[face_of])
    return limits


def _adaptive_tops(mesh: Mesh, settings: SliceSettings, height: float) -> FloatArray:
    min_h, max_h = settings.adaptive_min_height_mm, settings.adaptive_max_height_mm
    bin_mm = min_h / 4.0
    bins = max(1, math.ceil(height / bin_mm) + 1)
    limits = _slope_limits(mesh, settings, bin_mm, bins)
    tops = [settings.first_layer_height_mm]
    z = tops[0]
    while z < height - _EPS:
        h = max_h
        for _ in range(3):  # the span depends on h: shrink until the bound over [z, z + h] holds
            lo, hi = int(z / bin_mm), min(bins, math.ceil((z + h) / bin_mm) + 1)
            h = float(np.clip(limits[lo:hi].min(), min_h, max_h))
        remaining = height - z
        if remaining < h + min_h / 2:  # finish on the model's top instead of leaving a sliver
            h = max(min(remaining, max_h), min_h)
        z += h
        tops.append(z)
    return np.array(tops)
