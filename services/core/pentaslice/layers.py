"""The output of ``slice_layers``: one ``Area`` per layer, with what repairing the sections took."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pentaslice.geometry.types import Area, FloatArray


@dataclass(frozen=True)
class Layer:
    """One layer: the region to fill between ``z_mm - height_mm`` and ``z_mm``.

    index: 0-based; z_mm: top of the layer (the nozzle height while printing it). area: the part.
    support: the support body printed in this layer; support_interface: the dense support layers
    right under the part. Neither overlaps ``area`` (they keep the support's XY gap from it).
    """

    index: int
    z_mm: float
    height_mm: float
    area: Area
    support: Area = field(default_factory=Area)
    support_interface: Area = field(default_factory=Area)

    @property
    def bottom_mm(self) -> float:
        return self.z_mm - self.height_mm


@dataclass(frozen=True)
class SectionRepairs:
    """What was done to turn raw plane/mesh intersections into closed contours."""

    joined_ends: int = 0
    """Open chains whose ends were joined to another chain's end within the join tolerance."""
    closed_gaps: int = 0
    """Open chains closed by a straight segment across a gap no wider than ``gap_close_mm``."""
    wide_gaps: int = 0
    """Gaps wider than ``gap_close_mm`` closed anyway (nothing is dropped), with a warning."""
    widest_gap_mm: float = 0.0
    layers_repaired: int = 0
    """Layers on which any of the above happened."""

    @property
    def any(self) -> bool:
        return bool(self.joined_ends or self.closed_gaps or self.wide_gaps)


@dataclass(frozen=True)
class LayerStack:
    layers: tuple[Layer, ...]
    repairs: SectionRepairs = SectionRepairs()
    warnings: tuple[str, ...] = ()

    @property
    def height_mm(self) -> float:
        return self.layers[-1].z_mm if self.layers else 0.0


@dataclass(frozen=True)
class LayerCover:
    """What the finished part holds at and around the layers of a stack printed as one component.

    A component's layers end where the next component begins, so a layer whose neighbour above is
    cut away is not a top surface when another component will cover it. Skins are decided from
    these sections of the whole part, cut at the component's own planes: ``below`` at the planes
    under its first layer (nearest last), ``layers`` at each layer, ``above`` over its last layer
    (nearest first).
    """

    below: tuple[Area, ...]
    layers: tuple[Area, ...]
    above: tuple[Area, ...]


@dataclass(frozen=True)
class ComponentSlices:
    """One component's layers, in its frame.

    rotation: (3, 3) float64, part -> frame (frame point = rotation @ p - (0, 0, base_mm));
    direction: (3,) its build direction in part coordinates; base_mm: the base plane's height along
    ``direction``; stack: its layers (indices numbered across all components, in print order);
    cover: the whole part's sections at its planes; on_bed: it stands on the bed.
    """

    component: int
    direction: FloatArray
    rotation: FloatArray
    base_mm: float
    stack: LayerStack
    cover: LayerCover
    on_bed: bool

    def to_part(self, points: FloatArray) -> FloatArray:
        """Frame points ((n, 3) float64 mm) back in part coordinates."""
        shifted = np.asarray(points, dtype=np.float64) + np.array([0.0, 0.0, self.base_mm])
        out: FloatArray = shifted @ self.rotation
        return out
