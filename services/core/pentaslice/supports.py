"""The output of ``plan_supports``: where support goes, in the placed part's frame (build direction +Z).

Slicing turns a plan into support areas per layer, next to the part's own sections, so the support
is cut with exactly the layers of the part.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pentaslice.geometry.types import FloatArray, IntArray


def _frozen(array: np.ndarray, dtype: type) -> np.ndarray:
    out: np.ndarray = np.ascontiguousarray(array, dtype=dtype)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class SupportColumns:
    """Vertical stretches that need support, on a square grid of vertical rays.

    Entry s covers the cell of side ``cell_mm`` centred on ``origin_xy + (ix[s], iy[s]) * cell_mm``
    from ``bottom_mm[s]`` (the bed, or the top of the part below) up to ``top_mm[s]`` (the overhang
    above it minus the Z gap). ``on_bed[s]`` is True where the stretch starts on the bed. A cell may
    hold several stretches, one under each overhang above it.
    """

    origin_xy: FloatArray
    cell_mm: float
    ix: IntArray
    iy: IntArray
    bottom_mm: FloatArray
    top_mm: FloatArray
    on_bed: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin_xy", _frozen(self.origin_xy, np.float64).reshape(2))
        for name, dtype in (("ix", np.int64), ("iy", np.int64), ("bottom_mm", np.float64), ("top_mm", np.float64)):
            object.__setattr__(self, name, _frozen(getattr(self, name), dtype).reshape(-1))
        object.__setattr__(self, "on_bed", _frozen(self.on_bed, np.bool_).reshape(-1))
        lengths = {len(self.ix), len(self.iy), len(self.bottom_mm), len(self.top_mm), len(self.on_bed)}
        if len(lengths) != 1:
            raise ValueError(f"support column arrays differ in length: {sorted(lengths)}")

    def __len__(self) -> int:
        return len(self.ix)

    @property
    def volume_mm3(self) -> float:
        return float(np.clip(self.top_mm - self.bottom_mm, 0.0, None).sum()) * self.cell_mm**2

    @classmethod
    def empty(cls, cell_mm: float = 1.0) -> SupportColumns:
        none, index = np.zeros(0), np.zeros(0, dtype=np.int64)
        return cls(np.zeros(2), cell_mm, index, index, none, none, none.astype(bool))


@dataclass(frozen=True)
class TreeBranches:
    """Tree support as tapered round segments, each from an upper end down to a lower end.

    upper/lower: (b, 3) float64 mm centre points (upper z >= lower z); upper_radius_mm/lower_radius_mm:
    (b,) float64 radii at those ends. A horizontal cut at z through a segment is (close to) a disc
    centred on the segment at that z, with the radius interpolated linearly.
    """

    upper: FloatArray
    lower: FloatArray
    upper_radius_mm: FloatArray
    lower_radius_mm: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "upper", _frozen(self.upper, np.float64).reshape(-1, 3))
        object.__setattr__(self, "lower", _frozen(self.lower, np.float64).reshape(-1, 3))
        object.__setattr__(self, "upper_radius_mm", _frozen(self.upper_radius_mm, np.float64).reshape(-1))
        object.__setattr__(self, "lower_radius_mm", _frozen(self.lower_radius_mm, np.float64).reshape(-1))
        lengths = {len(self.upper), len(self.lower), len(self.upper_radius_mm), len(self.lower_radius_mm)}
        if len(lengths) != 1:
            raise ValueError(f"tree branch arrays differ in length: {sorted(lengths)}")

    def __len__(self) -> int:
        return len(self.upper)

    @classmethod
    def empty(cls) -> TreeBranches:
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0))


@dataclass(frozen=True)
class SupportPlan:
    """Everything slicing needs to cut the support, and what the report says about it.

    style: the support style (``lines``, ``grid``, ``columns``, ``tree``; ``none`` when no support is
    wanted). columns: where support is needed (for ``tree`` only the top ``interface_layers`` of it are
    printed, as a roof the tips hold up). tree: the branches, for style ``tree``.
    volume_mm3: the support volume the columns fill; contact_mm2: the area of the part resting on
    support (projected on the bed); bridged_mm2: flat spans left to bridging.
    """

    style: str
    columns: SupportColumns = field(default_factory=SupportColumns.empty)
    tree: TreeBranches = field(default_factory=TreeBranches.empty)
    volume_mm3: float = 0.0
    contact_mm2: float = 0.0
    bridged_mm2: float = 0.0
    warnings: tuple[str, ...] = ()
    tree_roof_mm: float = 0.0
    """How far under the columns' tops the tree's tips stop: the interface roof they hold up."""

    @property
    def empty(self) -> bool:
        return len(self.columns) == 0 and len(self.tree) == 0
