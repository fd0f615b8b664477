"""Five-axis slicing: each component with planes parallel to its own base (rotate, slice, keep the turn).

A component is turned into its frame (build direction up, base plane at z = 0) and sliced there
like a planar part. The whole part is cut at the same planes too, so the path stage can tell faces
another component will cover from real top and bottom surfaces.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from pentaslice.fiveaxis.components import ComponentTree
from pentaslice.fiveaxis.frames import frame_rotation
from pentaslice.geometry.tolerance import DEFAULT_TOLERANCE, Tolerance
from pentaslice.geometry.types import FloatArray, Mesh
from pentaslice.layers import ComponentSlices, LayerCover, LayerStack
from pentaslice.stages.slicing import sections_at, slice_layers
from pentaslice_contracts import SliceSettings

Progress = Callable[[float], None]


def _in_frame(mesh: Mesh, rotation: FloatArray, base_mm: float) -> Mesh:
    return Mesh(mesh.vertices @ rotation.T - np.array([0.0, 0.0, base_mm]), mesh.faces)


def _cover(
    whole: Mesh, stack: LayerStack, settings: SliceSettings, top: int, bottom: int, tol: Tolerance
) -> LayerCover:
    tops = np.array([layer.z_mm for layer in stack.layers])
    heights = np.array([layer.height_mm for layer in stack.layers])
    step = settings.layer_height_mm
    below = -step * (np.arange(bottom, 0, -1) - 0.5)
    above = tops[-1] + step * (np.arange(1, top + 1) - 0.5)
    planes = np.concatenate([below, tops - heights / 2.0, above])
    cut = sections_at(whole, planes, settings, tol)
    return LayerCover(tuple(cut[:bottom]), tuple(cut[bottom : bottom + len(tops)]), tuple(cut[bottom + len(tops) :]))


def slice_components(
    tree: ComponentTree,
    whole: Mesh,
    settings: SliceSettings,
    top_layers: int,
    bottom_layers: int,
    tol: Tolerance = DEFAULT_TOLERANCE,
    progress: Progress | None = None,
) -> tuple[ComponentSlices, ...]:
    """Every component of ``tree`` sliced in its frame; ``whole`` is the part they were cut from.

    ``top_layers`` and ``bottom_layers`` say how many planes the cover needs past the component's
    ends (the path settings' skin counts).
    """
    out: list[ComponentSlices] = []
    first_index = 0
    for n, component in enumerate(tree.components):
        rotation = frame_rotation(component.build_direction)
        base = 0.0 if component.plane is None else float(component.build_direction @ component.plane.point)
        stack = slice_layers(_in_frame(component.mesh, rotation, base), settings, tol)
        layers = tuple(replace(layer, index=first_index + i) for i, layer in enumerate(stack.layers))
        stack = replace(stack, layers=layers)
        first_index += len(layers)
        cover = _cover(_in_frame(whole, rotation, base), stack, settings, top_layers, bottom_layers, tol)
        out.append(
            ComponentSlices(
                component.index, component.build_direction, rotation, base, stack, cover, component.plane is None
            )
        )
        if progress is not None:
            progress((n + 1) / len(tree.components))
    return tuple(out)
