"""3+2 output for a table machine: each component's layers turned into machine coordinates, and the
table moves between components.

Toolpaths arrive in part coordinates. Every run of consecutive layers with the same component gets
one (A, C) pose from its tool axis; its points are mapped to machine XYZ, where its layers are planar
in Z and print as 3-axis layers. Before each run the emitter writes a table move: retract, lift to the
safe height, ``G0 A.. C..``, then travel to the run's first point. The table only turns between
runs, so printing feedrates stay exact.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.types import FloatArray
from pentaslice.kinematics import Cartesian, TableAC
from pentaslice.stages.gcode.turn_height import Turn, sphere_height_mm, turn_heights_mm
from pentaslice.toolpaths import Z_AXIS, Extrusion, LayerPlan, Move, Toolpaths, Travel
from pentaslice_contracts.errors import MeshError
from pentaslice_contracts.profiles import NozzleBody

SAME_AXIS = 1e-6
"""Tool axes closer than this (unit vectors, any component) are the same axis."""
PLANAR_MM = 1e-6
"""Mapped points of a layer this close in machine Z are on its plane: rounding noise of the rotation."""


@dataclass(frozen=True)
class ComponentPose:
    """A run of consecutive layers of one component and the table pose that prints it.

    first_layer: position of the run's first layer in the program; layer_count: its layers;
    tool_axis: (3,) float64 unit vector, part coordinates; a_deg, c_deg: the machine angles.
    """

    component: int
    first_layer: int
    layer_count: int
    tool_axis: FloatArray
    a_deg: float
    c_deg: float


@dataclass(frozen=True)
class TableMove:
    """The table move written before layer ``layer`` (program position): to (a_deg, c_deg), via ``safe_z_mm``.

    time_s: how long the table turns, from the pose before.
    """

    layer: int
    component: int
    a_deg: float
    c_deg: float
    safe_z_mm: float
    time_s: float


@dataclass(frozen=True)
class TableProgram:
    """What the emitter prints: machine-coordinate layers (tool axis +Z) and the table moves, by layer."""

    layers: tuple[LayerPlan, ...]
    moves: dict[int, TableMove]
    poses: tuple[ComponentPose, ...]
    safe_z_mm: float
    volume: Cartesian


def _runs(toolpaths: Toolpaths) -> list[tuple[int, int]]:
    """(start, stop) program positions of the runs of consecutive layers with one component."""
    layers = toolpaths.layers
    cuts = [0, *(i for i in range(1, len(layers)) if layers[i].component != layers[i - 1].component), len(layers)]
    return [(a, b) for a, b in itertools.pairwise(cuts) if b > a]


def _run_axis(toolpaths: Toolpaths, start: int, stop: int) -> FloatArray:
    """The tool axis all extrusions of the run share ((3,) unit vector); ``MeshError`` when they differ."""
    plans = toolpaths.layers[start:stop]
    axis = np.asarray(plans[0].tool_axis, dtype=np.float64).reshape(3)
    axis = axis / np.linalg.norm(axis)
    for plan in plans:
        axes = [plan.tool_axis, *(m.tool_axis for m in plan.moves if isinstance(m, Extrusion))]
        deviation = np.abs(np.asarray(axes, dtype=np.float64).reshape(-1, 3) - axis).max()
        if deviation > SAME_AXIS:
            raise MeshError(
                f"layer {plan.index} of component {plan.component} tilts the tool differently from the"
                f" component's first layer ({axis.round(4).tolist()}); a table machine prints each component"
                " with one tool axis (3+2 printing)"
            )
    return axis


def component_poses(toolpaths: Toolpaths, kinematics: TableAC) -> tuple[ComponentPose, ...]:
    """The pose of every run of layers in program order, C unwrapped from run to run (starting at 0).

    Raises ``MeshError`` when a run's tool axis is beyond the A limits or its layers disagree on it.
    """
    poses = []
    previous_c = 0.0
    for start, stop in _runs(toolpaths):
        axis = _run_axis(toolpaths, start, stop)
        try:
            a_deg, c_deg = kinematics.angles_for(axis, previous_c)
        except MeshError as exc:
            raise MeshError(f"component {toolpaths.layers[start].component}: {exc}") from None
        poses.append(ComponentPose(toolpaths.layers[start].component, start, stop - start, axis, a_deg, c_deg))
        previous_c = c_deg
    return tuple(poses)


def _map_plan(plan: LayerPlan, kinematics: TableAC, pose: ComponentPose) -> LayerPlan:
    """``plan`` in machine coordinates: every point mapped, tool axis +Z, z_mm the layer plane's machine Z."""
    a_deg, c_deg = pose.a_deg, pose.c_deg
    pieces = [m.points if isinstance(m, Extrusion) else np.reshape(m.to, (1, 3)) for m in plan.moves]
    counts = np.array([len(p) for p in pieces], dtype=np.int64)
    mapped = kinematics.to_machine(np.concatenate([np.zeros((0, 3)), *pieces]), a_deg, c_deg)
    extruded = np.repeat([isinstance(m, Extrusion) for m in plan.moves], counts)
    if extruded.any() and np.ptp(mapped[extruded, 2]) <= PLANAR_MM:
        # One Z for the whole plane, so the layer is written (and printed) as a flat 3-axis layer.
        level = float(mapped[extruded, 2].max())
        mapped[np.abs(mapped[:, 2] - level) <= PLANAR_MM, 2] = level
    parts = np.split(mapped, np.cumsum(counts)[:-1]) if len(pieces) else []
    moves: list[Move] = []
    for move, points in zip(plan.moves, parts, strict=True):
        if isinstance(move, Extrusion):
            moves.append(Extrusion(move.role, points, move.width_mm, move.height_mm, Z_AXIS))
        else:
            moves.append(Travel(points[0], move.retract, move.z_hop_mm))
    if extruded.any():
        top_z = float(mapped[extruded, 2].max())
    else:
        # Every point of the plane n.p = z_mm has the same machine Z; z_mm * n is one of them.
        top_z = float(kinematics.to_machine(plan.z_mm * pose.tool_axis[None], a_deg, c_deg)[0, 2])
    return LayerPlan(plan.index, top_z, plan.height_mm, tuple(moves), plan.component, Z_AXIS)


def table_program(toolpaths: Toolpaths, kinematics: TableAC, safe_lift_mm: float, body: NozzleBody) -> TableProgram:
    """The layers in machine coordinates and a table move before every run of one component.

    Each move lifts ``safe_lift_mm`` clear of what turns under the nozzle ``body`` (``turn_height``);
    before the first run, where the nozzle starts is unknown, it lifts above the sphere everything
    turns within. Raises ``MeshError`` for an unreachable tool axis and for a lift
    above the machine's Z range.
    """
    volume = kinematics.volume
    if volume is None:
        raise ValueError("a table machine without a work volume cannot be written for")
    poses = component_poses(toolpaths, kinematics)
    layers: list[LayerPlan] = []
    turns: dict[int, Turn] = {}
    for n, pose in enumerate(poses):
        run = [
            _map_plan(plan, kinematics, pose)
            for plan in toolpaths.layers[pose.first_layer : pose.first_layer + pose.layer_count]
        ]
        leave, arrive = _last_point(layers), _first_point(run)
        if n > 0 and leave is not None and arrive is not None:
            came_from = (poses[n - 1].a_deg, poses[n - 1].c_deg)
            turns[n] = Turn(came_from, (pose.a_deg, pose.c_deg), leave, arrive, pose.first_layer)
        layers.extend(run)
    bound = sphere_height_mm(toolpaths, kinematics, safe_lift_mm)
    heights = dict(
        zip(turns, turn_heights_mm(toolpaths, kinematics, body, list(turns.values()), safe_lift_mm), strict=True)
    )
    moves: dict[int, TableMove] = {}
    angles = (0.0, 0.0)  # the table's A and C before the pose: homed before the first
    for n, pose in enumerate(poses):
        safe_z = min(heights.get(n, bound), bound)
        if safe_z > volume.height_mm and (n > 0 or (pose.a_deg, pose.c_deg) != (0.0, 0.0)):
            raise MeshError(
                f"turning the table safely needs the nozzle at Z = {safe_z:.1f} mm (clear of the part and the"
                f" {kinematics.table_radius_mm:g} mm table), the machine reaches {volume.height_mm:g} mm; use a smaller"
                " part or a smaller fiveaxis.safe_lift_mm"
            )
        time_s = kinematics.rotation_time_s(*angles, pose.a_deg, pose.c_deg)
        moves[pose.first_layer] = TableMove(pose.first_layer, pose.component, pose.a_deg, pose.c_deg, safe_z, time_s)
        angles = (pose.a_deg, pose.c_deg)
    highest = max((moves[p.first_layer].safe_z_mm for p in poses[1:]), default=bound)
    return TableProgram(tuple(layers), moves, poses, highest, volume)


def _last_point(layers: list[LayerPlan]) -> FloatArray | None:
    for plan in reversed(layers):
        if plan.moves:
            last = plan.moves[-1]
            return last.points[-1] if isinstance(last, Extrusion) else np.asarray(last.to, dtype=np.float64)
    return None


def _first_point(layers: list[LayerPlan]) -> FloatArray | None:
    for plan in layers:
        if plan.moves:
            first = plan.moves[0]
            return first.points[0] if isinstance(first, Extrusion) else np.asarray(first.to, dtype=np.float64)
    return None
