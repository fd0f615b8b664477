"""Generated multi-branch test parts for the five-axis work (issue 5), and the files to feed them in as.

Test helper (imported by tests as ``fiveaxis_parts``, like ``printability``). Every part is a closed,
outward-wound ``Mesh`` standing on z = 0 with its bounding box centred on x = y = 0:

- ``gamma_part``: a Γ post-and-arm (12 x 12 mm post, 40 mm tall; a 12 x 12 mm arm 40 mm out from its top);
- ``y_part``: a Y (cylinder trunk, two cylinder branches leaning either way in the XZ plane, a ball at the
  joint so the union has no slivers);
- ``spiral_rod``: a round rod along a helix, rising from a short vertical foot on the bed.

``sampled_cloud`` turns a mesh into the noisy surface samples of the point-cloud variants; ``stl_bytes``,
``xyz_bytes``, ``ply_bytes`` and ``pcd_bytes`` write the files a test hands to the CLI or the API.
Each builder's docstring gives the volume it should have (the tests hold them to it).
"""

from __future__ import annotations

import math
import struct

import manifold3d
import numpy as np
from numpy.typing import NDArray

from pentaslice.geometry.types import Mesh

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_CIRCLE_SEGMENTS = 64
"""Facets round a cylinder: the polygon's area is 0.16 % under the circle's."""


def _to_mesh(shape: manifold3d.Manifold) -> Mesh:
    """``shape`` as a Mesh, moved so that it stands on z = 0 with its bounding box centred on x = y = 0."""
    raw = shape.to_mesh()
    vertices = np.asarray(raw.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(raw.tri_verts, dtype=np.int64)
    return _placed(vertices, faces)


def _placed(vertices: FloatArray, faces: IntArray) -> Mesh:
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    offset = np.array([-(low[0] + high[0]) / 2.0, -(low[1] + high[1]) / 2.0, -low[2]])
    return Mesh(vertices + offset, faces)


def gamma_part(post_mm: float = 12.0, height_mm: float = 40.0, arm_mm: float = 40.0) -> Mesh:
    """A Γ: a square post ``post_mm`` wide and ``height_mm`` tall with an arm of the same square section
    reaching ``arm_mm`` out along +X from the top of the post, its top flush with the post's.

    Volume: post_mm^2 (height_mm + arm_mm); 11 520 mm^3 by default. The arm's underside is a horizontal
    overhang of arm_mm x post_mm: the part needs support on a 3-axis printer.
    """
    post = manifold3d.Manifold.cube((post_mm, post_mm, height_mm))
    arm = manifold3d.Manifold.cube((arm_mm, post_mm, post_mm)).translate((post_mm, 0.0, height_mm - post_mm))
    return _to_mesh(post + arm)


def y_part(
    branch_deg: float = 55.0,
    trunk_radius_mm: float = 6.0,
    trunk_mm: float = 30.0,
    branch_radius_mm: float = 5.0,
    branch_mm: float = 35.0,
) -> Mesh:
    """A Y: a vertical cylinder trunk and two cylinder branches that start at the centre of the trunk's top
    and lean ``branch_deg`` from vertical, one towards +X and one towards -X. A ball of the trunk's radius
    at the joint fills the crotch.

    Volume: ``y_part_volume`` (8 600 mm^3 by default, the facets' 0.16 % aside).
    """
    trunk = manifold3d.Manifold.cylinder(trunk_mm, trunk_radius_mm, circular_segments=_CIRCLE_SEGMENTS)
    joint = manifold3d.Manifold.sphere(trunk_radius_mm, _CIRCLE_SEGMENTS).translate((0.0, 0.0, trunk_mm))
    shape = trunk + joint
    for lean in (branch_deg, -branch_deg):
        branch = manifold3d.Manifold.cylinder(branch_mm, branch_radius_mm, circular_segments=_CIRCLE_SEGMENTS)
        shape = shape + branch.rotate((0.0, lean, 0.0)).translate((0.0, 0.0, trunk_mm))
    return _to_mesh(shape)


def y_part_volume(
    trunk_radius_mm: float = 6.0, trunk_mm: float = 30.0, branch_radius_mm: float = 5.0, branch_mm: float = 35.0
) -> float:
    """Analytic volume (mm^3) of ``y_part``: the trunk, the upper half of the joint ball, and each branch less
    the part of it inside the ball. The branches' small overlap just outside the ball (< 0.5 %) is ignored."""
    big, small = trunk_radius_mm, branch_radius_mm
    trunk = math.pi * big**2 * trunk_mm
    dome = 2.0 / 3.0 * math.pi * big**3
    # the branch cylinder inside the ball: full section up to s0, then the ball's cap
    s0 = math.sqrt(max(big**2 - small**2, 0.0))
    inside = math.pi * (small**2 * s0 + big**2 * (big - s0) - (big**3 - s0**3) / 3.0)
    return trunk + dome + 2.0 * (math.pi * small**2 * branch_mm - inside)


# --- spiral rod ---------------------------------------------------------------------------------------


def spiral_centreline(
    helix_radius_mm: float = 15.0,
    pitch_mm: float = 40.0,
    turns: float = 1.25,
    foot_mm: float = 25.0,
    bend_radius_mm: float = 8.0,
) -> FloatArray:
    """(n, 3) float64 mm: the spiral rod's centre line from the bed up. A vertical foot ``foot_mm`` long,
    a circular bend of ``bend_radius_mm`` (in the plane x = helix radius) turning it into the helix's
    tangent, then the helix (right-handed about +Z, ``turns`` turns of ``pitch_mm``). Not yet centred."""
    rise = pitch_mm / (2.0 * math.pi)  # mm of height per radian
    tangent = np.array([0.0, helix_radius_mm, rise]) / math.hypot(helix_radius_mm, rise)
    bend = math.acos(float(tangent[2]))  # from vertical to the helix's tangent
    dy, dz = bend_radius_mm * (1.0 - math.cos(bend)), bend_radius_mm * math.sin(bend)
    helix_z0 = foot_mm + dz
    foot = np.array([[helix_radius_mm, -dy, 0.0], [helix_radius_mm, -dy, foot_mm]])
    phi = np.linspace(0.0, bend, max(2, math.ceil(math.degrees(bend) / 4.0)) + 1)[1:]
    arc = np.stack(
        [
            np.full_like(phi, helix_radius_mm),
            -dy + bend_radius_mm * (1.0 - np.cos(phi)),
            foot_mm + bend_radius_mm * np.sin(phi),
        ],
        axis=1,
    )
    sweep = 2.0 * math.pi * turns
    theta = np.linspace(0.0, sweep, math.ceil(math.degrees(sweep) / 2.0) + 1)[1:]
    helix = np.stack(
        [helix_radius_mm * np.cos(theta), helix_radius_mm * np.sin(theta), helix_z0 + rise * theta], axis=1
    )
    return np.vstack([foot, arc, helix])


def tube_mesh(centreline: FloatArray, radius_mm: float, ring_points: int = 24) -> Mesh:
    """A closed tube of ``ring_points``-gon section round ``centreline`` ((n, 3) float64 mm), capped flat at
    both ends, wound outward. Frames are parallel-transported along the line, so the rings do not twist;
    the line must bend no tighter than ``radius_mm``. Not moved."""
    line = np.asarray(centreline, dtype=np.float64)
    steps = np.diff(line, axis=0)
    steps /= np.linalg.norm(steps, axis=1)[:, None]
    # the tangent at a point: the mean of the steps either side (the ends take their one step)
    tangents = np.vstack([steps[:1], steps[:-1] + steps[1:], steps[-1:]])
    tangents /= np.linalg.norm(tangents, axis=1)[:, None]
    normals = np.empty_like(line)
    seed = np.array([1.0, 0.0, 0.0]) if abs(tangents[0, 0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    normal = seed - tangents[0] * float(seed @ tangents[0])
    for k, tangent in enumerate(tangents):
        normal = normal - tangent * float(normal @ tangent)  # carried over, made square to the new tangent
        normal /= np.linalg.norm(normal)
        normals[k] = normal
    binormals = np.cross(tangents, normals)
    angle = np.linspace(0.0, 2.0 * math.pi, ring_points, endpoint=False)
    # counter-clockwise round the tangent (normal -> binormal), so the side faces below point outward
    offsets = np.cos(angle)[None, :, None] * normals[:, None, :] + np.sin(angle)[None, :, None] * binormals[:, None, :]
    rings = (line[:, None, :] + radius_mm * offsets).reshape(-1, 3)
    count = len(line)
    ring = np.arange(ring_points)
    nxt = (ring + 1) % ring_points
    base = (np.arange(count - 1) * ring_points)[:, None]
    a, b = base + ring, base + nxt  # this ring
    c, d = a + ring_points, b + ring_points  # the next ring
    sides = np.concatenate([np.stack([a, b, d], -1), np.stack([a, d, c], -1)], axis=1).reshape(-1, 3)
    first_centre, last_centre = len(rings), len(rings) + 1
    start_cap = np.stack([np.full(ring_points, first_centre), nxt, ring], axis=1)
    last = (count - 1) * ring_points
    end_cap = np.stack([np.full(ring_points, last_centre), last + ring, last + nxt], axis=1)
    vertices = np.vstack([rings, line[:1], line[-1:]])
    faces = np.vstack([sides, start_cap, end_cap]).astype(np.int64)
    return Mesh(vertices, faces)


def spiral_rod(
    rod_radius_mm: float = 3.0,
    helix_radius_mm: float = 15.0,
    pitch_mm: float = 40.0,
    turns: float = 1.25,
    foot_mm: float = 25.0,
    ring_points: int = 24,
) -> Mesh:
    """A rod of ``rod_radius_mm`` along ``spiral_centreline``: it stands on its flat foot end on the bed and
    climbs ``turns`` turns of a helix, the helix leaning about 67 degrees from vertical by default, starting 25 mm
    above the bed: a table that tilts that far must keep its rim clear of the nozzle.

    Volume: section area x centre-line length (the tube bends far gentler than its radius), i.e.
    ``spiral_rod_volume``; the 24-gon section is 1.1 % under the circle.
    """
    line = spiral_centreline(helix_radius_mm, pitch_mm, turns, foot_mm)
    tube = tube_mesh(line, rod_radius_mm, ring_points)
    return _placed(np.asarray(tube.vertices), np.asarray(tube.faces))


def spiral_rod_volume(
    rod_radius_mm: float = 3.0, helix_radius_mm: float = 15.0, pitch_mm: float = 40.0, turns: float = 1.25,
    foot_mm: float = 25.0, bend_radius_mm: float = 8.0,
) -> float:  # fmt: skip
    """Analytic volume (mm^3) of ``spiral_rod`` with a round section: pi r^2 times the centre line's length
    (foot + bend arc + helix)."""
    rise = pitch_mm / (2.0 * math.pi)
    bend = math.acos(rise / math.hypot(helix_radius_mm, rise))
    helix = 2.0 * math.pi * turns * math.hypot(helix_radius_mm, rise)
    return math.pi * rod_radius_mm**2 * (foot_mm + bend_radius_mm * bend + helix)


# --- point clouds and files ---------------------------------------------------------------------------


def sampled_cloud(mesh: Mesh, count: int, noise_mm: float = 0.05, seed: int = 0) -> tuple[FloatArray, FloatArray]:
    """``count`` surface samples of ``mesh``: faces chosen by area, points uniform on each face, then moved by
    Gaussian noise of ``noise_mm`` (standard deviation per axis). Returns points (count, 3) float64 mm and
    the sampled faces' outward unit normals (count, 3) float64 (noise-free)."""
    rng = np.random.default_rng(seed)
    corners = mesh.triangles
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    double_area = np.linalg.norm(cross, axis=1)
    keep = double_area > 0.0
    corners, cross, double_area = corners[keep], cross[keep], double_area[keep]
    face = rng.choice(len(corners), size=count, p=double_area / double_area.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1.0  # fold the far half of the parallelogram back into the triangle
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    tri = corners[face]
    points = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    points = points + rng.normal(0.0, noise_mm, size=points.shape) if noise_mm > 0.0 else points
    normals = cross[face] / double_area[face, None]
    return points.astype(np.float64), normals.astype(np.float64)


def stl_bytes(mesh: Mesh) -> bytes:
    """Binary STL of ``mesh`` (little-endian float32, face normals from the winding)."""
    tri = mesh.triangles.astype(np.float64)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1)
    normal = np.divide(normal, length[:, None], out=np.zeros_like(normal), where=length[:, None] > 0)
    record = np.dtype([("normal", "<f4", 3), ("corners", "<f4", (3, 3)), ("attribute", "<u2")])
    table = np.zeros(len(tri), dtype=record)
    table["normal"] = normal
    table["corners"] = tri
    header = b"pentaslice test part".ljust(80, b" ")
    return header + struct.pack("<I", len(tri)) + table.tobytes()


def xyz_bytes(points: FloatArray, normals: FloatArray | None = None) -> bytes:
    """ASCII point cloud, one ``x y z`` (or ``x y z nx ny nz``) line per point, 6 decimals."""
    columns = points if normals is None else np.hstack([points, normals])
    lines = [" ".join(f"{value:.6f}" for value in row) for row in columns.tolist()]
    return ("\n".join(lines) + "\n").encode()


def ply_bytes(points: FloatArray, normals: FloatArray | None = None) -> bytes:
    """Binary little-endian PLY of a point cloud: vertex properties float x y z (and nx ny nz), no faces."""
    names = ["x", "y", "z"] + ([] if normals is None else ["nx", "ny", "nz"])
    columns = points if normals is None else np.hstack([points, normals])
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(points)}"]
    header += [f"property float {name}" for name in names] + ["end_header"]
    return ("\n".join(header) + "\n").encode() + np.ascontiguousarray(columns, dtype="<f4").tobytes()


def pcd_bytes(points: FloatArray, normals: FloatArray | None = None, binary: bool = False) -> bytes:
    """PCD v0.7 point cloud (ASCII, or ``binary``: little-endian float32 rows), fields x y z [normal_x ...]."""
    names = ["x", "y", "z"] + ([] if normals is None else ["normal_x", "normal_y", "normal_z"])
    columns = points if normals is None else np.hstack([points, normals])
    header = [
        "# .PCD v0.7 - Point Cloud Data file format", "VERSION 0.7", f"FIELDS {' '.join(names)}",
        f"SIZE {' '.join(['4'] * len(names))}", f"TYPE {' '.join(['F'] * len(names))}",
        f"COUNT {' '.join(['1'] * len(names))}", f"WIDTH {len(points)}", "HEIGHT 1", "VIEWPOINT 0 0 0 1 0 0 0",
        f"POINTS {len(points)}", f"DATA {'binary' if binary else 'ascii'}",
    ]  # fmt: skip
    head = ("\n".join(header) + "\n").encode()
    if binary:
        return head + np.ascontiguousarray(columns, dtype="<f4").tobytes()
    return head + xyz_bytes(points, normals)
