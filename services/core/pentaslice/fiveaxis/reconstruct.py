"""A closed surface from an oriented point cloud: a signed distance on a grid, then marching cubes.

Slicing, the cuts into components, the overhang measure and the 3-axis baseline all want a solid
with exact sections. A scan has no faces, so one is made once, at load: a signed distance to the
samples' tangent planes (positive inside, where the outward normals point away from it) on a grid
near the samples, its sign elsewhere, and scikit-image's marching cubes (Lewiner) for its zero
level. The grid is padded so the surface always closes.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from pentaslice.geometry.components import connected_components
from pentaslice.geometry.types import FloatArray, Mesh, PointCloud
from pentaslice_contracts.errors import MeshError

BoolArray = NDArray[np.bool_]
GRID_CELLS = 160
"""Grid cells along the cloud's longest side (finer costs cube-law time; 0.2 mm layers do not need finer)."""
NEIGHBOURS = 8
PAD_CELLS = 5
BAND_CELLS = 3
COARSE = 4
FLOOR_BAND_MM = 0.5
CLEAR_VOTE = 0.8
"""A region off the band takes the band's sign along its edge when this share of that edge agrees."""
MAX_GRID_POINTS = 12_000_000


def cloud_grid_step_mm(points: FloatArray, spacing_mm: float) -> float:
    """Grid step for ``points`` ((n, 3) mm): a fixed share of the longest side, never finer than the samples."""
    size = float(np.ptp(points, axis=0).max())
    return max(size / GRID_CELLS, 1.5 * spacing_mm)


def _denoised(tree: cKDTree, points: FloatArray, normals: FloatArray, workers: int) -> FloatArray:
    """Each sample moved along its normal onto the mean plane of its neighbours (scan noise averaged out)."""
    _, index = tree.query(points, k=NEIGHBOURS, workers=workers)
    offset = np.einsum("ij,ij->i", points[index].mean(axis=1) - points, normals)
    out: FloatArray = points + offset[:, None] * normals
    return out


def _signed_distance(
    tree: cKDTree, anchors: FloatArray, normals: FloatArray, grid: FloatArray, step: float, workers: int
) -> FloatArray:
    """Weighted mean distance of ``grid`` points to their nearest samples' tangent planes, > 0 inside.

    A continuous field: taking the nearest plane alone is sharper at edges but jumps where the
    nearest sample changes face, and marching cubes then leaves non-manifold seams. The price is
    that sharp convex edges come out rounded by a fraction of the grid step.
    """
    distance, index = tree.query(grid, k=NEIGHBOURS, workers=workers)
    along = np.einsum("gkj,gkj->gk", anchors[index] - grid[:, None, :], normals[index])
    weight = np.exp(-((distance / (0.3 * step)) ** 2)) + 1e-12
    out: FloatArray = (weight * along).sum(axis=1) / weight.sum(axis=1)
    return out


def _narrow_band(points: FloatArray, low: FloatArray, step: float, shape: tuple[int, ...]) -> BoolArray:
    """Grid points within ``BAND_CELLS`` of a sample: the only ones whose distance is computed."""
    from scipy import ndimage

    band = np.zeros(shape, dtype=bool)
    cells = np.clip(np.rint((points - low) / step).astype(np.int64), 0, np.array(shape) - 1)
    band[cells[:, 0], cells[:, 1], cells[:, 2]] = True
    grown: BoolArray = ndimage.binary_dilation(band, iterations=BAND_CELLS)
    return grown


def _coarse_inside(
    tree: cKDTree, points: FloatArray, normals: FloatArray, low: FloatArray, step: float, shape: tuple[int, ...]
) -> BoolArray:
    """Inside test per grid point from the nearest sample's normal, evaluated on a grid COARSE times coarser
    (far from the data nearest-sample queries are slow, and only the sign is wanted there)."""
    coarse_shape = tuple(-(-n // COARSE) + 1 for n in shape)
    axes = [low[k] + COARSE * step * np.arange(coarse_shape[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    _, nearest = tree.query(grid)
    along = np.einsum("ij,ij->i", points[nearest] - grid, normals[nearest])
    coarse = along.reshape(coarse_shape) > 0.0
    index = [
        np.minimum(np.rint(np.arange(n) / COARSE).astype(np.int64), c - 1)
        for n, c in zip(shape, coarse_shape, strict=True)
    ]
    inside: BoolArray = coarse[np.ix_(*index)]
    return inside


def _off_band_sign(band: BoolArray, volume: FloatArray, fallback: Callable[[], BoolArray], step: float) -> None:
    """Fill ``volume`` off the band: each region off it takes the sign the band shows along its edge.

    A region whose edge disagrees (a scan's hole lets the outside in) falls back to ``fallback()``
    point by point; it is only worked out when some region needs it (its queries cost seconds).
    """
    from scipy import ndimage

    labels, count = ndimage.label(~band)
    edge = band & ndimage.binary_dilation(~band)
    near = ndimage.maximum_filter(labels, size=3)[edge]  # the region each edge point borders
    inside_votes = np.bincount(near, weights=(volume[edge] > 0.0).astype(np.float64), minlength=count + 1)
    votes = np.bincount(near, minlength=count + 1).astype(np.float64)
    share = np.divide(inside_votes, votes, out=np.zeros(count + 1), where=votes > 0)
    region_inside = share > 0.5
    clear = (share > CLEAR_VOTE) | (share < 1.0 - CLEAR_VOTE)
    off = ~band
    settled = clear[labels]
    inside = region_inside[labels] if settled[off].all() else np.where(settled, region_inside[labels], fallback())
    volume[off] = np.where(inside[off], step, -step)


def surface_from_cloud(cloud: PointCloud, spacing_mm: float, name: str = "cloud", workers: int = 1) -> Mesh:
    """A watertight mesh ((n, 3) mm vertices, outward winding) through ``cloud``'s samples.

    ``cloud`` must carry outward normals (``prepare_cloud``); ``spacing_mm`` is its sample spacing;
    ``workers``: threads of the neighbour queries.
    The distance is computed only near the samples; off that band only its sign, on a coarser grid.
    Raises MeshError when the samples enclose no volume.
    """
    from skimage.measure import marching_cubes  # only point-cloud inputs need it

    if cloud.normals is None:
        raise ValueError("surface_from_cloud needs oriented normals")
    points, normals = cloud.points, cloud.normals
    step = cloud_grid_step_mm(points, spacing_mm)
    low = points.min(axis=0) - PAD_CELLS * step
    extent = points.max(axis=0) + PAD_CELLS * step - low
    if float(np.prod(extent / step)) > MAX_GRID_POINTS:
        step *= float((np.prod(extent / step) / MAX_GRID_POINTS) ** (1.0 / 3.0))
    shape = tuple(int(v) for v in np.ceil(extent / step).astype(np.int64) + 1)
    band = _narrow_band(points, low, step, shape)
    where = np.argwhere(band)
    tree = cKDTree(points)
    anchors = _denoised(tree, points, normals, workers)
    volume = np.zeros(shape)
    for start in range(0, len(where), 1 << 18):  # bounded memory: k neighbours per grid point
        chunk = where[start : start + (1 << 18)]
        volume[tuple(chunk.T)] = _signed_distance(tree, anchors, normals, low + step * chunk, step, workers)
    _off_band_sign(band, volume, lambda: _coarse_inside(tree, points, normals, low, step, shape), step)
    # the grid's border is outside: the surface must close inside the grid
    for axis in range(3):
        border: list[slice] = [slice(None)] * 3
        border[axis] = slice(0, 1)
        volume[tuple(border)] = -step
        border[axis] = slice(-1, None)
        volume[tuple(border)] = -step
    if volume.max() <= 0.0:
        raise MeshError(
            f"{name}: the points enclose no volume (an open sheet?); five-axis printing needs a closed surface"
        )
    spacing = (step, step, step)
    vertices, faces, _, _ = marching_cubes(volume, 0.0, spacing=spacing, gradient_direction="ascent")  # type: ignore[no-untyped-call]
    mesh = _largest_body(Mesh(vertices + low, faces.astype(np.int64)))
    tri = mesh.triangles
    signed = float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()) / 6.0
    if signed < 0.0:
        mesh = Mesh(mesh.vertices, mesh.faces[:, ::-1])
    return _flat_bottom(mesh, points, name)


def _flat_bottom(mesh: Mesh, points: FloatArray, name: str) -> Mesh:
    """``mesh`` cut flat where the scan stood: at the median height of the samples within FLOOR_BAND_MM
    of the lowest one (the base face's samples, whose noise spreads them about it).

    The distance field rounds convex edges outwards a little, so the lowest corner of the surface
    would be a point below the real base; the part must stand on its base face, not on that point.
    """
    from pentaslice.fiveaxis.components import from_manifold, to_manifold

    z = points[:, 2]
    floor = float(np.median(z[z <= z.min() + FLOOR_BAND_MM]))
    solid = to_manifold(mesh).trim_by_plane((0.0, 0.0, 1.0), floor)
    if solid.is_empty():
        raise MeshError(f"{name}: the points enclose no volume above their lowest ones")
    return from_manifold(solid)


def _largest_body(mesh: Mesh) -> Mesh:
    """The largest connected piece (by enclosed volume): specks where a stray normal made a sign flip
    are dropped. Pieces are the vertex-connected sets of faces (marching cubes shares its vertices)."""
    faces = mesh.faces
    count, labels = connected_components(
        len(mesh.vertices), np.concatenate([faces[:, 0], faces[:, 1]]), np.concatenate([faces[:, 1], faces[:, 2]])
    )
    if count <= 1:
        return mesh
    tri = mesh.vertices[faces]
    signed = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0
    body = labels[faces[:, 0]]
    best = int(np.argmax(np.abs(np.bincount(body, weights=signed, minlength=count))))
    kept = faces[body == best]
    used, inverse = np.unique(kept, return_inverse=True)
    return Mesh(mesh.vertices[used], inverse.reshape(kept.shape).astype(np.int64))
