"""Frozen geometry value types. Arrays are stored read-only so a stage cannot mutate its input."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def _frozen(array: NDArray[np.generic], dtype: type, columns: int) -> NDArray[np.generic]:
    out: NDArray[np.generic] = np.ascontiguousarray(array, dtype=dtype)
    if out.ndim != 2 or out.shape[1] != columns:
        raise ValueError(f"expected an (n, {columns}) array, got shape {out.shape}")
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh in mm.

    vertices: (n, 3) float64 mm; faces: (m, 3) int64 indices into vertices, counter-clockwise seen
    from outside.
    """

    vertices: FloatArray
    faces: IntArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "vertices", _frozen(self.vertices, np.float64, 3))
        object.__setattr__(self, "faces", _frozen(self.faces, np.int64, 3))

    @property
    def triangles(self) -> FloatArray:
        """(m, 3, 3) float64 mm: the corner coordinates of every face."""
        return self.vertices[self.faces]

    @cached_property
    def bounds(self) -> FloatArray:
        """(2, 3) float64 mm: min and max corner."""
        if len(self.vertices) == 0:
            return np.zeros((2, 3))
        out = np.array([self.vertices.min(axis=0), self.vertices.max(axis=0)])
        out.flags.writeable = False
        return out

    def translated(self, offset: FloatArray) -> Mesh:
        return Mesh(self.vertices + np.asarray(offset, dtype=np.float64), self.faces)


def signed_area(points: FloatArray) -> float:
    """Shoelace area of a closed ring given without its closing point; > 0 when counter-clockwise."""
    x, y = points[:, 0], points[:, 1]
    # np.roll(y, -1), without its overhead: this runs for every ring of every layer
    return 0.5 * float(np.dot(x, np.concatenate([y[1:], y[:1]])) - np.dot(y, np.concatenate([x[1:], x[:1]])))


@dataclass(frozen=True)
class Loop:
    """A closed ring of (n, 2) float64 mm points; point 0 is not repeated at the end."""

    points: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "points", _frozen(self.points, np.float64, 2))

    @property
    def area(self) -> float:
        """Signed area in mm^2 (> 0 counter-clockwise)."""
        return signed_area(self.points)

    @property
    def length(self) -> float:
        closed = np.vstack([self.points, self.points[:1]])
        return float(np.linalg.norm(np.diff(closed, axis=0), axis=1).sum())

    def reversed(self) -> Loop:
        return Loop(self.points[::-1])


@dataclass(frozen=True)
class Island:
    """One connected region: a counter-clockwise outer loop and clockwise holes."""

    outer: Loop
    holes: tuple[Loop, ...] = ()

    @property
    def area(self) -> float:
        return self.outer.area + sum(h.area for h in self.holes)

    @property
    def loops(self) -> tuple[Loop, ...]:
        return (self.outer, *self.holes)


@dataclass(frozen=True)
class Area:
    """A planar region made of islands (what a layer, a skin or an infill region is)."""

    islands: tuple[Island, ...] = ()

    @property
    def area(self) -> float:
        return sum(i.area for i in self.islands)

    @property
    def is_empty(self) -> bool:
        return not self.islands

    def loops(self) -> list[Loop]:
        return [loop for island in self.islands for loop in island.loops]


@dataclass(frozen=True)
class Polyline:
    """An open chain of (n, 2) or (n, 3) float64 mm points."""

    points: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))

    def __post_init__(self) -> None:
        pts = np.ascontiguousarray(self.points, dtype=np.float64)
        pts.flags.writeable = False
        object.__setattr__(self, "points", pts)

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())


@dataclass(frozen=True)
class PointCloud:
    """Surface samples of a solid: points (n, 3) float64 mm and, when known, outward unit normals (n, 3).

    normals is None when the input carried none; ``pentaslice.fiveaxis.normals`` estimates them.
    """

    points: FloatArray
    normals: FloatArray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "points", _frozen(self.points, np.float64, 3))
        if self.normals is not None:
            normals = _frozen(self.normals, np.float64, 3)
            if len(normals) != len(self.points):
                raise ValueError(f"{len(self.points)} points but {len(normals)} normals")
            object.__setattr__(self, "normals", normals)

    def __len__(self) -> int:
        return len(self.points)
