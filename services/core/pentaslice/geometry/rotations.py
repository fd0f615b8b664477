"""Rotations as extrinsic x-y-z Euler angles in degrees (about the fixed X, then Y, then Z axes).

The conventions are scipy's ``Rotation.from_euler("xyz", ..., degrees=True)`` and
``as_euler("xyz", degrees=True)``, whose import costs about 0.4 s of a cold CLI start: the
middle angle lies in [-90, 90], the others in [-180, 180], and in gimbal lock (the Y angle within
1e-7 rad of +-90 degrees, where only the sum or difference of the X and Z turns is defined) the
Z angle is 0 and the X angle carries the whole turn.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from pentaslice.geometry.types import FloatArray

_GIMBAL_RAD = 1e-7
"""How close to +-90 degrees the Y angle counts as gimbal lock (scipy's threshold)."""


def euler_xyz_matrix(angles_deg: ArrayLike) -> FloatArray:
    """(3, 3) float64 rotation matrix of the turns (x, y, z) degrees about the fixed X, Y and Z
    axes, in that order: R = Rz @ Ry @ Rx."""
    x, y, z = np.radians(np.asarray(angles_deg, dtype=np.float64).reshape(3))
    cx, sx, cy, sy, cz, sz = np.cos(x), np.sin(x), np.cos(y), np.sin(y), np.cos(z), np.sin(z)
    about_x = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    about_y = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    about_z = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    matrix: FloatArray = about_z @ about_y @ about_x
    return matrix


def euler_xyz_deg(matrix: ArrayLike) -> tuple[float, float, float]:
    """The extrinsic (x, y, z) angles in degrees of a (3, 3) rotation matrix, as
    :func:`euler_xyz_matrix` takes them.

    With R = Rz Ry Rx: R[2, 0] = -sin y, (R[2, 1], R[2, 2]) = cos y (sin x, cos x) and
    (R[1, 0], R[0, 0]) = cos y (sin z, cos z). In gimbal lock (cos y ~ 0) z is taken as 0, and
    then R = Ry(+-90) Rx(x) gives x from the first two rows of the middle column.
    """
    r = np.asarray(matrix, dtype=np.float64).reshape(3, 3)
    # atan2 with the hypot keeps y accurate near +-90 degrees, where asin(-R[2, 0]) is not.
    cos_y = math.hypot(r[0, 0], r[1, 0])
    y = math.atan2(-r[2, 0], cos_y)
    if abs(abs(y) - math.pi / 2.0) <= _GIMBAL_RAD:
        x = math.atan2(r[0, 1], r[1, 1]) if y > 0.0 else math.atan2(-r[0, 1], r[1, 1])
        z = 0.0
    else:
        x = math.atan2(r[2, 1], r[2, 2])
        z = math.atan2(r[1, 0], r[0, 0])
    return math.degrees(x), math.degrees(y), math.degrees(z)
