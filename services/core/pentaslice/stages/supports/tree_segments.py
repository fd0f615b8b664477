"""Tree branch segments as the grower makes them, level by level, joined into straight runs at the end."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice.supports import TreeBranches


@dataclass
class Segments:
    """Segments as they are made, joined into straight runs at the end."""

    upper: list[FloatArray]
    lower: list[FloatArray]
    upper_r: list[FloatArray]
    lower_r: list[FloatArray]
    branch: list[IntArray]
    shape: list[FloatArray]
    """(s, 3): the step (dx, dy) and radius change of a level step; NaN for the one-off segments."""

    def add(
        self,
        upper: FloatArray,
        lower: FloatArray,
        upper_r: FloatArray,
        lower_r: FloatArray,
        branch: IntArray,
        shape: FloatArray | None = None,
    ) -> None:
        if len(upper) == 0:
            return
        self.upper.append(upper)
        self.lower.append(lower)
        self.upper_r.append(upper_r)
        self.lower_r.append(lower_r)
        self.branch.append(branch)
        self.shape.append(np.full((len(upper), 3), np.nan) if shape is None else shape)

    def joined(self) -> TreeBranches:
        if not self.upper:
            return TreeBranches.empty()
        upper, lower = np.concatenate(self.upper), np.concatenate(self.lower)
        upper_r, lower_r = np.concatenate(self.upper_r), np.concatenate(self.lower_r)
        branch, shape = np.concatenate(self.branch), np.concatenate(self.shape)
        order = np.lexsort((-upper[:, 2], branch))
        branch, shape = branch[order], shape[order]
        start = np.ones(len(order), dtype=bool)
        same_shape = np.all(np.abs(shape[1:] - shape[:-1]) < 1e-7, axis=1)
        start[1:] = (branch[1:] != branch[:-1]) | ~same_shape
        first = order[start]
        last = order[np.append(np.flatnonzero(start)[1:], len(order)) - 1]
        return TreeBranches(upper[first], lower[last], upper_r[first], lower_r[last])
