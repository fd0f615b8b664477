"""``segment_branches``: cut a part at its concave joints and at the overhanging turns of its skeleton.

1. The surface as an oriented point cloud: the input cloud, or samples of the mesh.
2. Concave joints between supervoxels give the first planes (``fiveaxis.concavity``).
3. Each component's L1-medial skeleton gives planes where it turns away from the component's build
   direction (``fiveaxis.skeleton``), walking it from its base to its ends; each slides back to where
   the branch beyond it starts being straight (``fiveaxis.slide``).
4. The planes cut the mesh into a component tree (``fiveaxis.components``), in print order.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pentaslice.fiveaxis.bridges import bridged_mm2
from pentaslice.fiveaxis.components import Component, ComponentTree, split_components, to_manifold
from pentaslice.fiveaxis.concavity import concave_joints
from pentaslice.fiveaxis.normals import prepare_cloud
from pentaslice.fiveaxis.overhang import component_overhang_mm2, residual_overhang_mm2
from pentaslice.fiveaxis.sampling import sample_surface
from pentaslice.fiveaxis.segmentation import Segmentation
from pentaslice.fiveaxis.skeleton import l1_medial_skeleton, turn_planes
from pentaslice.fiveaxis.slide import slide_back
from pentaslice.fiveaxis.table_clearance import below_table, clear_of_table
from pentaslice.fiveaxis.types import CutPlane
from pentaslice.forked import Forked, can_fork
from pentaslice.geometry.types import FloatArray, Mesh, PointCloud
from pentaslice_contracts.errors import MeshError
from pentaslice_contracts.profiles import NozzleBody
from pentaslice_contracts.settings import FiveAxisSettings

SKELETON_SAMPLES = 1000
"""Down-sampled points the L1-medial skeleton contracts (the paper's few hundred to a thousand)."""
MIN_COMPONENT_POINTS = 2000
PRINTABLE_OVERHANG_DEG = 55.0
"""Steeper than this from its component's direction a surface prints in the air (the issue's support-free rule)."""
UNPRINTABLE_SHARE = 0.02
MIN_UNPRINTABLE_MM2 = 50.0
"""Unprintable surface tolerated: 2 % of the part's surface, at least this much: fitting noise at
joints, and the ripples a scan's reconstructed surface has, whose facets point every way."""
TURN_SLACK_DEG = 2.0
"""A turn this close to the limit counts as past it: a branch whose joint plane was tilted back onto
the limit turns by exactly the limit, and skeleton noise must not decide whether it is cut."""


MIN_TURN_OVERHANG_MM2 = 1.0
"""Less surface than this beyond the turn limit is fitting noise at a cut, not a turning branch."""
REACH_SLACK_DEG = 5.0
"""A plane this far past the tilt limit is fitting noise (a skeleton's direction wobbles): it is tilted
back onto the limit rather than dropped."""


def _reachable(plane: CutPlane, tilt_limit_deg: float) -> CutPlane | None:
    """``plane`` if the table can turn its normal upright, tilted onto the limit if it is just past it, else None."""
    tilt = float(np.degrees(plane.tilt_rad))
    if tilt <= tilt_limit_deg:
        return plane
    if tilt > tilt_limit_deg + REACH_SLACK_DEG:
        return None
    return plane.tilted_to(float(np.radians(tilt_limit_deg)))


def _component_start(component: Component) -> FloatArray:
    if component.plane is not None:
        return component.plane.point
    vertices = component.mesh.vertices
    low = vertices[:, 2] <= vertices[:, 2].min() + 1e-6
    return np.asarray(vertices[low].mean(axis=0))


def _skeleton_planes(component: Component, settings: FiveAxisSettings, seed: int) -> list[CutPlane]:
    count = max(MIN_COMPONENT_POINTS, settings.sample_points // 4)
    cloud = sample_surface(component.mesh, count, seed)
    skeleton = l1_medial_skeleton(cloud.points, SKELETON_SAMPLES, seed)
    radius = float(np.median(skeleton.radius_mm)) if len(skeleton.radius_mm) else 1.0
    planes = turn_planes(
        skeleton,
        _component_start(component),
        component.build_direction,
        settings.skeleton_turn_deg - TURN_SLACK_DEG,
        min_length_mm=max(2.0 * radius, 1.0),
    )
    if not planes:
        return []
    solid = to_manifold(component.mesh)
    placed: list[CutPlane] = []
    for plane in planes:
        before = ([] if component.plane is None else [component.plane]) + placed
        placed.append(slide_back(plane, solid, before))
    return placed


def _skeleton_planes_of(components: list[Component], settings: FiveAxisSettings, workers: int) -> list[CutPlane]:
    """``_skeleton_planes`` of every component, in order: up to ``workers`` at once, the others in forked
    children (a skeleton takes 1-2 s of one core, and the components' skeletons do not depend on each other)."""
    if workers <= 1 or len(components) <= 1 or not can_fork():
        return [p for c in components for p in _skeleton_planes(c, settings, 0)]
    found: list[CutPlane] = []
    for first in range(0, len(components), workers):
        batch = components[first : first + workers]
        children = [Forked(functools.partial(_skeleton_planes, c, settings, 0)) for c in batch[1:]]
        try:
            here = _skeleton_planes(batch[0], settings, 0)
        except BaseException:
            for child in children:
                child.cancel()
            raise
        found += here
        for child in children:
            found += child.result()
    return found


def segment_branches(
    mesh: Mesh,
    settings: FiveAxisSettings,
    max_tilt_deg: float,
    cloud: PointCloud | None = None,
    name: str = "model",
    body: NozzleBody | None = None,
    bridge_max_mm: float = 0.0,
    workers: int = 1,
) -> Segmentation:
    """Components of ``mesh`` (a closed solid in part coordinates on z = 0) for support-free printing.

    ``cloud``: the surface as given (a point-cloud input, cleaned and with outward normals); None
    samples the mesh. ``max_tilt_deg``: the largest build-direction tilt the table reaches;
    ``body``: the nozzle body, whose carriage must clear the table (None: not checked here);
    ``bridge_max_mm``: flat spans held on two sides up to this long print as bridges; ``workers``: processes
    the components' skeletons may use (forked; the result does not depend on it). Raises
    MeshError when the cloud is unusable (see ``prepare_cloud``), the mesh is not closed, or the
    components would leave surface in the air.
    """
    notes: tuple[str, ...] = ()
    if cloud is None or cloud.normals is None:
        prepared = prepare_cloud(sample_surface(mesh, settings.sample_points, 0), settings, name)
        cloud, notes = prepared.cloud, prepared.warnings
    points, normals = cloud.points, cloud.normals  # a loaded cloud was cleaned and oriented then
    assert normals is not None
    joints = concave_joints(points, normals, settings)
    clearance = settings.collision_clearance_mm
    cut = _cut_at_joints(
        mesh, joints.planes, joints.seed_resolution_mm, settings, max_tilt_deg, body, bridge_max_mm, workers
    )
    verdict = _Verdict.of(cut.tree, bridge_max_mm, body, clearance)
    if joints.fold_planes and verdict.fails:
        # The joints read as one plane per fold (a π's bar ends, each freed by its own fold) may print
        # where planes through several folds at once do not: keep the reading with fewer flaws.
        other = _cut_at_joints(
            mesh, joints.fold_planes, joints.seed_resolution_mm, settings, max_tilt_deg, body, bridge_max_mm, workers
        )
        other_verdict = _Verdict.of(other.tree, bridge_max_mm, body, clearance)
        if other_verdict.rank < verdict.rank:
            cut, verdict = other, other_verdict
    tree, planes, warnings = cut.tree, cut.planes, [*notes, *cut.warnings]
    if len(tree.components) == 0:
        raise MeshError(f"{name}: segmentation left no component to print")
    overhang = tuple(residual_overhang_mm2(tree, settings.overhang_angle_deg))
    _refuse_overhangs(verdict, name, warnings)
    return Segmentation(
        tree, tuple(planes), len(points), joints.supervoxels, len(joints.edge_points), overhang, tuple(warnings)
    )


@dataclass(frozen=True)
class _Cut:
    tree: ComponentTree
    planes: list[CutPlane]
    warnings: list[str]


def _cut_at_joints(
    mesh: Mesh,
    joint_planes: Sequence[CutPlane],
    seed_mm: float,
    settings: FiveAxisSettings,
    max_tilt_deg: float,
    body: NozzleBody | None,
    bridge_max_mm: float,
    workers: int,
) -> _Cut:
    """The components of ``mesh`` cut at ``joint_planes`` and then at its skeletons' turns."""
    warnings: list[str] = []
    planes: list[CutPlane] = []
    for plane in joint_planes:
        if plane.rms_mm > seed_mm:
            # a fold that no plane follows (an organic blob's creases): cutting there would not free a branch
            where = ", ".join(f"{c:.1f}" for c in plane.point)
            warnings.append(
                f"the concave fold at ({where}) mm is not flat enough to cut at (its points lie {plane.rms_mm:.1f} mm"
                " from the best plane), so it was not used"
            )
            continue
        reached = _reachable(plane, max_tilt_deg)
        if reached is not None:
            planes.append(reached if body is None else clear_of_table(reached, body, settings.collision_clearance_mm))
        else:
            warnings.append(_unreachable(plane, max_tilt_deg))
    tree = split_components(mesh, planes)
    used = [p for p in planes if any(c.plane is p for c in tree.components)]
    if len(used) < len(planes):
        # A joint plane that frees no branch (one under a π's bridge) must not take part in sharing out
        # what lies beyond two sibling planes: cut again without it.
        warnings.extend(tree.warnings)
        planes, tree = used, split_components(mesh, used)
    # One skeleton walk per component of the concave split: each walk follows its branch to the end,
    # turning the build direction at every plane it places, so the components those planes make need
    # no second look (their short skeletons would only add noise).
    cuts = [c.plane for c in tree.components if c.plane is not None]
    turning = [c for c in tree.components if _may_turn(c, cuts, settings, bridge_max_mm)]
    found = _skeleton_planes_of(turning, settings, workers)
    new = [p for p in found if not any(_same_plane(p, q) for q in planes)]
    turned = [_reachable(p, max_tilt_deg) for p in new]
    warnings.extend(_unreachable(p, max_tilt_deg) for p, r in zip(new, turned, strict=True) if r is None)
    usable = [p for p in turned if p is not None]
    if usable:
        planes.extend(usable)
        tree = split_components(mesh, planes)
    warnings.extend(tree.warnings)
    return _Cut(tree, planes, warnings)


def _may_turn(component: Component, cuts: list[CutPlane], settings: FiveAxisSettings, bridge_max_mm: float) -> bool:
    """Whether ``component`` has surface a skeleton cut could free: facing down beyond the turn limit.

    A branch that turns past the limit from its build direction faces down past it on its underside;
    one that does nothing of the kind needs no skeleton (1-2 s of L1-medial contraction each), nor
    does one whose only such surface is a span it bridges (the ceiling between a π's legs).
    """
    limit = settings.skeleton_turn_deg - TURN_SLACK_DEG
    area = component_overhang_mm2(component, cuts, limit)
    if area <= MIN_TURN_OVERHANG_MM2:
        return False
    return area - bridged_mm2(component, cuts, limit, bridge_max_mm) > MIN_TURN_OVERHANG_MM2


@dataclass(frozen=True)
class _Verdict:
    """What keeps a reading's components from printing: per component, the surface beyond
    PRINTABLE_OVERHANG_DEG that no bridge holds (mm^2); how much of it is tolerated; whether some
    component would put the carriage into the table (``below_table``)."""

    unprintable: list[float]
    tolerated_mm2: float
    blocked: bool

    @staticmethod
    def of(tree: ComponentTree, bridge_max_mm: float, body: NozzleBody | None, clearance_mm: float) -> _Verdict:
        blocked = body is not None and any(below_table(c, body, clearance_mm) for c in tree.components)
        return _Verdict(_unprintable_by_component(tree, bridge_max_mm), _tolerated_mm2(tree), blocked)

    @property
    def in_the_air(self) -> bool:
        return max(self.unprintable, default=0.0) > self.tolerated_mm2

    @property
    def fails(self) -> bool:
        return self.blocked or self.in_the_air

    @property
    def rank(self) -> tuple[bool, float]:
        """Smaller is better: a reading that prints first, then less surface in the air."""
        return self.fails, float(sum(self.unprintable))


def _unprintable_by_component(tree: ComponentTree, bridge_max_mm: float) -> list[float]:
    """Per component, the surface beyond PRINTABLE_OVERHANG_DEG that does not print as a bridge (mm^2)."""
    cuts = [c.plane for c in tree.components if c.plane is not None]
    steep = residual_overhang_mm2(tree, PRINTABLE_OVERHANG_DEG)
    return [
        max(0.0, area - (bridged_mm2(c, cuts, PRINTABLE_OVERHANG_DEG, bridge_max_mm) if area > 0.0 else 0.0))
        for c, area in zip(tree.components, steep, strict=True)
    ]


def _tolerated_mm2(tree: ComponentTree) -> float:
    area = sum(_surface_mm2(c.mesh) for c in tree.components)
    return max(MIN_UNPRINTABLE_MM2, UNPRINTABLE_SHARE * area)


def _refuse_overhangs(verdict: _Verdict, name: str, notes: list[str]) -> None:
    """MeshError when the components leave surface that would print in the air.

    Beyond PRINTABLE_OVERHANG_DEG from its own component's direction a surface cannot be printed
    without support, unless it is a flat span its component bridges; printing it anyway would be a
    wrong print, so the job fails and says why. (A carriage in the table is the collision check's to
    report, with the layer.)
    """
    if not verdict.in_the_air:
        return
    unprintable = verdict.unprintable
    worst = int(np.argmax(unprintable))
    reasons = [n for n in notes if "beyond its" in n][:1]
    why = (
        f" ({reasons[0]})"
        if reasons
        else " (overhangs no cut at a joint or a skeleton turn frees: a span, a loop, a blob)"
    )
    raise MeshError(
        f"{name} cannot print support-free on this machine: {sum(unprintable):.0f} mm^2 of its surface, most of it on"
        f" component {worst}, still overhangs more than {PRINTABLE_OVERHANG_DEG:.0f} degrees{why}; print it"
        " planar with supports (mode planar), or change fiveaxis.tilt_limit_deg or fiveaxis.skeleton_turn_deg"
    )


def _surface_mm2(mesh: Mesh) -> float:
    tri = mesh.triangles
    return float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum() / 2.0)


def _same_plane(a: CutPlane, b: CutPlane) -> bool:
    return bool(float(a.normal @ b.normal) > 0.98 and abs(float(a.side(b.point[None])[0])) < 1.0)


def _unreachable(plane: CutPlane, limit_deg: float) -> str:
    tilt = float(np.degrees(plane.tilt_rad))
    where = ", ".join(f"{c:.1f}" for c in plane.point)
    return (
        f"the {plane.kind} cut at ({where}) mm would need the table tilted {tilt:.0f} degrees, beyond its"
        f" {limit_deg:.0f}-degree limit, so that branch prints in its parent's direction"
    )
