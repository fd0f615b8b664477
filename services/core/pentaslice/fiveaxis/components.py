"""Split a solid at its segmentation planes into components, and order them as a tree.

Each plane only cuts the branch it was found on: the solid is split by the (infinite) plane, and
of the pieces on the plane's positive side only the one whose cut face holds the plane's point
becomes the child; pieces the plane merely grazes elsewhere stay with the parent. Printing order is
the tree order: a component stands on the bed or on its parent's cut face, so every parent comes
first.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import manifold3d as mf
import numpy as np
import shapely

from pentaslice.fiveaxis.types import CutPlane
from pentaslice.geometry.types import FloatArray, Mesh
from pentaslice_contracts.errors import MeshError

Z_UP = np.array([0.0, 0.0, 1.0])
ON_PLANE_MM = 1e-4
"""A vertex this close to a cut plane lies on the cut face (manifold3d cuts in double precision)."""
MIN_CHILD_RATIO = 0.01
"""A cut that splits off less than this share of the part's volume is not worth a table turn."""
FACE_REACH_MM = 1.0
"""The plane's point may lie this far outside the cut face it belongs to (fitting noise)."""


@dataclass(frozen=True)
class Component:
    """One piece of the part, printed with one table orientation.

    plane: the cut it stands on (None: it stands on the bed); build_direction: (3,) float64 unit
    vector, the tool axis while it prints (the plane's normal, +Z on the bed); parent: index of the
    component whose cut face it stands on; mesh: the piece, in part coordinates.
    """

    index: int
    parent: int | None
    plane: CutPlane | None
    build_direction: FloatArray
    mesh: Mesh
    volume_mm3: float


@dataclass(frozen=True)
class ComponentTree:
    """Components in print order (every parent before its children) and the planes that were not used."""

    components: tuple[Component, ...]
    warnings: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.components)


@dataclass
class _Piece:
    solid: mf.Manifold
    parent: int | None
    plane: CutPlane | None
    direction: FloatArray
    children: list[int] = field(default_factory=list)


def to_manifold(mesh: Mesh) -> mf.Manifold:
    """The solid ``mesh`` encloses, for exact plane cuts; MeshError when it is not a closed manifold."""
    # manifold3d takes writeable arrays only, and our meshes are frozen: copy
    vertices = np.array(mesh.vertices, dtype=np.float64, order="C")
    solid = mf.Manifold(mf.Mesh64(vert_properties=vertices, tri_verts=mesh.faces.astype(np.uint64)))
    if solid.status() != mf.Error.NoError or solid.is_empty():
        raise MeshError(
            "five-axis printing cuts the part into components, which needs a closed (watertight) mesh, and this"
            f" one is not ({str(solid.status()).split('.')[-1]}); repair the mesh or give a point cloud"
        )
    return solid


def from_manifold(solid: mf.Manifold) -> Mesh:
    mesh = solid.to_mesh64()
    return Mesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts, dtype=np.int64))


def _plane_basis(normal: FloatArray) -> tuple[FloatArray, FloatArray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(normal, u)


def _face_distance(solid: mf.Manifold, plane: CutPlane) -> float:
    """How far the plane's point lies from the face ``solid`` has on the plane (inf: no face there)."""
    vertices = np.asarray(solid.to_mesh64().vert_properties)[:, :3]
    on = vertices[np.abs(plane.side(vertices)) < ON_PLANE_MM]
    if len(on) < 3:
        return float("inf")
    u, v = _plane_basis(plane.normal)
    rel = on - plane.point
    hull = shapely.convex_hull(shapely.multipoints(np.column_stack([rel @ u, rel @ v])))
    return float(shapely.distance(hull, shapely.Point(0.0, 0.0)))


def _holds(solid: mf.Manifold, point: FloatArray) -> bool:
    """Whether ``point`` lies in ``solid`` (or within FACE_REACH_MM of it)."""
    probe = mf.Manifold.cube((2 * FACE_REACH_MM,) * 3, center=True).translate(tuple(point))
    return bool((solid ^ probe).volume() > 0.0)


def _touches_bed(solid: mf.Manifold, bed_z: float) -> bool:
    return bool(solid.bounding_box()[2] <= bed_z + ON_PLANE_MM)


def _siblings(plane: CutPlane, planes: Sequence[CutPlane]) -> list[CutPlane]:
    """The ``planes`` that cut off a branch beside ``plane``'s rather than inside or under it.

    Only joints fork: skeleton planes follow one branch in a chain, each inside the last one's piece.
    """
    if plane.kind != "concave":
        return []
    return [
        q
        for q in planes
        if q is not plane
        and q.kind == "concave"
        and float(plane.side(q.point[None])[0]) < -ON_PLANE_MM
        and float(q.side(plane.point[None])[0]) < -ON_PLANE_MM
    ]


def _below_later_siblings(child: mf.Manifold, siblings: list[CutPlane]) -> tuple[mf.Manifold, list[mf.Manifold]]:
    """``child`` without what lies on a later sibling's side of that sibling's plane (and that part).

    Two branches forking from one joint have planes that cross above the crotch. What lies on the
    positive side of both goes to the branch printed later: it then stands on its own plane all
    along, and the earlier branch lies wholly under that plane, out of the later one's nozzle. Left
    to the earlier branch, that wedge would lean over the later one and meet its nozzle.
    """
    given_back: list[mf.Manifold] = []
    for q in siblings:
        extra, kept = child.split_by_plane(tuple(q.normal), float(q.normal @ q.point))
        if kept.is_empty():
            continue
        child = kept
        if not extra.is_empty():
            given_back.append(extra)
    return child, given_back


def _cut(
    piece: _Piece, plane: CutPlane, bed_z: float, siblings: list[CutPlane], split: _Split
) -> tuple[mf.Manifold, mf.Manifold] | str:
    """(child, rest) of cutting ``piece`` at ``plane`` (``split``: that cut, as ``_owner`` made it), or
    why the plane does not cut off a branch there (for the warning)."""
    negative, parts, reach = split.negative, split.parts, split.reach
    if not parts or negative.is_empty():
        return "the part lies all on one side of it"
    best = int(np.argmin(reach))
    if reach[best] > FACE_REACH_MM:
        return "its point is off the part's section there"
    if _touches_bed(parts[best], bed_z):
        return "the piece beyond it stands on the bed"
    # a later plane is a sibling only if its point is not on this branch (a spiral's later turns
    # can lie on the far side of this plane and still belong to it)
    siblings = [q for q in siblings if not _holds(parts[best], q.point)]
    child, given_back = _below_later_siblings(parts[best], siblings)
    others = [p for k, p in enumerate(parts) if k != best]
    rest = mf.Manifold.batch_boolean([negative, *others, *given_back], mf.OpType.Add)
    # A plane through a curved branch (a spiral) meets it again further on: what lies past that second
    # crossing is cut off from the parent and hangs on the child, so it goes with the child.
    kept, carried = _split_off_base(rest, piece, bed_z)
    if carried:
        child = mf.Manifold.batch_boolean([child, *carried], mf.OpType.Add)
    return child, kept


def _split_off_base(rest: mf.Manifold, piece: _Piece, bed_z: float) -> tuple[mf.Manifold, list[mf.Manifold]]:
    """(the parts of ``rest`` still joined to what ``piece`` stands on, the parts that are not)."""
    parts = rest.decompose()
    if len(parts) <= 1:
        return rest, []
    if piece.plane is None:
        based = [_touches_bed(p, bed_z) for p in parts]
    else:
        based = [_face_distance(p, piece.plane) <= FACE_REACH_MM for p in parts]
    if not any(based):
        return rest, []
    kept = [p for p, b in zip(parts, based, strict=True) if b]
    carried = [p for p, b in zip(parts, based, strict=True) if not b]
    return mf.Manifold.batch_boolean(kept, mf.OpType.Add), carried


@dataclass(frozen=True)
class _Split:
    """A piece cut at a plane: the negative side, the positive side's parts and how far each part's
    face on the plane lies from the plane's point."""

    negative: mf.Manifold
    parts: list[mf.Manifold]
    reach: list[float]


def _split(solid: mf.Manifold, plane: CutPlane) -> _Split:
    positive, negative = solid.split_by_plane(tuple(plane.normal), float(plane.normal @ plane.point))
    parts = [] if positive.is_empty() else positive.decompose()
    return _Split(negative, parts, [_face_distance(p, plane) for p in parts])


def _owner(pieces: list[_Piece], plane: CutPlane) -> tuple[int, _Split] | None:
    """The piece the plane's point lies in or on (nearest cut face wins among candidates), with its cut."""
    best: tuple[int, _Split] | None = None
    best_d = FACE_REACH_MM
    for k, piece in enumerate(pieces):
        low = np.array(piece.solid.bounding_box()[:3]) - FACE_REACH_MM
        high = np.array(piece.solid.bounding_box()[3:]) + FACE_REACH_MM
        if np.any(plane.point < low) or np.any(plane.point > high):
            continue
        split = _split(piece.solid, plane)
        d = min(split.reach, default=float("inf"))
        if d <= best_d:
            best, best_d = (k, split), d
    return best


def split_components(mesh: Mesh, planes: Sequence[CutPlane], bed_z: float = 0.0) -> ComponentTree:
    """Cut ``mesh`` (a closed solid in part coordinates, standing on z = ``bed_z``) at ``planes``, in order.

    A plane whose positive side holds no branch of its own at its point (it would cut off a piece
    that also stands on the bed, or less than ``MIN_CHILD_RATIO`` of the part) is skipped with a
    warning that says which. Raises MeshError for a mesh that is not a closed manifold.
    """
    whole = to_manifold(mesh)
    total = whole.volume()
    pieces = [_Piece(whole, None, None, Z_UP.copy())]
    warnings: list[str] = []
    for n, plane in enumerate(planes):
        found = _owner(pieces, plane)
        later = _siblings(plane, planes[n + 1 :])
        cut = (
            "it does not pass through the part"
            if found is None
            else _cut(pieces[found[0]], plane, bed_z, later, found[1])
        )
        if not isinstance(cut, str) and cut[0].volume() < MIN_CHILD_RATIO * total:
            cut = f"the piece beyond it is {100.0 * cut[0].volume() / total:.1f} % of the part"
        if found is None or isinstance(cut, str):
            where = ", ".join(f"{c:.1f}" for c in plane.point)
            warnings.append(
                f"the {plane.kind} cut at ({where}) mm cuts off no branch of its own ({cut}), so it was not used"
            )
            continue
        child, rest = cut
        owner = found[0]
        parent = pieces[owner]
        pieces[owner] = _Piece(rest, parent.parent, parent.plane, parent.direction, [])
        index = len(pieces)
        pieces.append(_Piece(child, owner, plane, plane.normal.copy()))
        # children of the piece that was cut now stand on whichever side their own cut face is
        for k in parent.children:
            own = pieces[k].plane
            assert own is not None  # a child always stands on a cut
            if plane.side(own.point[None])[0] > ON_PLANE_MM:
                pieces[k].parent = index
                pieces[index].children.append(k)
            else:
                pieces[owner].children.append(k)
        pieces[owner].children.append(index)
    return ComponentTree(_in_print_order(pieces), tuple(warnings))


def _in_print_order(pieces: list[_Piece]) -> tuple[Component, ...]:
    order: list[int] = []
    queue = [k for k, p in enumerate(pieces) if p.parent is None]
    while queue:
        k = queue.pop(0)
        order.append(k)
        queue.extend(sorted(pieces[k].children))
    new_index = {old: new for new, old in enumerate(order)}
    out = []
    for old in order:
        piece = pieces[old]
        parent = None if piece.parent is None else new_index[piece.parent]
        out.append(
            Component(
                new_index[old], parent, piece.plane, piece.direction, from_manifold(piece.solid), piece.solid.volume()
            )
        )
    return tuple(out)
