"""A component's frame: the part turned so that the component's build direction points up (+Z).

The turn is the table's: A about X, then C about Z, with A = acos(n_z) and C = atan2(n_x, n_y), so
a component's frame differs from the machine's coordinates only by a shift. Infill angles set in
the frame are therefore the angles the machine prints.
"""

from __future__ import annotations

import numpy as np

from pentaslice.geometry.types import FloatArray, PointCloud

UPRIGHT_TILT = 1e-9
"""Below this |sin(A)| the direction is +Z and C is free (0 is taken)."""


def table_angles(direction: FloatArray) -> tuple[float, float]:
    """(A, C) in radians that turn ``direction`` ((3,) unit vector, part coordinates) to +Z."""
    n = np.asarray(direction, dtype=np.float64)
    n = n / np.linalg.norm(n)
    a = float(np.arccos(np.clip(n[2], -1.0, 1.0)))
    c = 0.0 if np.hypot(n[0], n[1]) < UPRIGHT_TILT else float(np.arctan2(n[0], n[1]))
    return a, c


def frame_rotation(direction: FloatArray) -> FloatArray:
    """(3, 3) float64 rotation R = Rx(A) Rz(C) with R @ direction = +Z (part -> frame)."""
    a, c = table_angles(direction)
    ca, sa, cc, sc = np.cos(a), np.sin(a), np.cos(c), np.sin(c)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
    rz = np.array([[cc, -sc, 0.0], [sc, cc, 0.0], [0.0, 0.0, 1.0]])
    out: FloatArray = rx @ rz
    return out


def moved_like(cloud: PointCloud, before: FloatArray, after: FloatArray) -> PointCloud:
    """``cloud`` moved by the rigid motion that took ``before`` to ``after`` ((n, 3) mm, the same points).

    Placement turns and shifts a part's mesh; its point cloud must follow. The motion is recovered
    from the mesh (Kabsch: SVD of the centred cross-covariance), so placement need not know about clouds.
    """
    src_c, dst_c = before.mean(axis=0), after.mean(axis=0)
    u, _, vt = np.linalg.svd((before - src_c).T @ (after - dst_c))
    flip = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(vt.T @ u.T)))])
    rotation = vt.T @ flip @ u.T
    normals = None if cloud.normals is None else cloud.normals @ rotation.T
    return PointCloud((cloud.points - src_c) @ rotation.T + dst_c, normals)
