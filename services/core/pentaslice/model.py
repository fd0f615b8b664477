"""The values loading, orienting and placing parts take and return."""

from __future__ import annotations

from dataclasses import dataclass, fields

from pentaslice.geometry.types import Mesh, PointCloud


@dataclass(frozen=True)
class ModelSource:
    """One input file: its name (for the format, the extension and messages) and its raw bytes.

    The core never opens files itself; the CLI, the worker or a test reads them.
    """

    name: str
    data: bytes


@dataclass(frozen=True)
class MeshRepairs:
    """What loading changed or found, summed over every input part.

    merged_vertices counts vertices that were merged into another one: near-duplicates within the
    merge tolerance, plus exact duplicates in indexed formats (OBJ, PLY, 3MF). STL repeats every
    shared corner by design, so for STL only near-duplicates count. open_edges and
    non_manifold_edges are left as they are (the slicer copes); they are only counted.
    """

    merged_vertices: int = 0
    dropped_degenerate_faces: int = 0
    dropped_duplicate_faces: int = 0
    flipped_faces: int = 0
    open_edges: int = 0
    non_manifold_edges: int = 0
    bodies: int = 0

    def __add__(self, other: MeshRepairs) -> MeshRepairs:
        return MeshRepairs(**{f.name: getattr(self, f.name) + getattr(other, f.name) for f in fields(self)})

    def summary(self) -> list[str]:
        """One human sentence per non-zero finding (a single body is not a finding)."""
        sentences = []
        if self.merged_vertices:
            sentences.append(f"Merged {_count(self.merged_vertices, 'duplicate vertex', 'duplicate vertices')}.")
        if self.dropped_degenerate_faces:
            faces = _count(self.dropped_degenerate_faces, "degenerate face")
            sentences.append(f"Dropped {faces} (repeated corners, or zero area and loose).")
        if self.dropped_duplicate_faces:
            faces = _count(self.dropped_duplicate_faces, "duplicate face")
            sentences.append(f"Dropped {faces} (repeats, and back-to-back pairs that cancel out).")
        if self.flipped_faces:
            faces = _count(self.flipped_faces, "face")
            sentences.append(f"Flipped {faces} so every body is wound counter-clockwise seen from outside.")
        if self.open_edges:
            edges = _count(self.open_edges, "open edge")
            sentences.append(f"Found {edges} (holes in the surface); the slicer closes the gaps they leave.")
        if self.non_manifold_edges:
            edges = _count(self.non_manifold_edges, "non-manifold edge")
            sentences.append(f"Found {edges} (shared by more than two faces).")
        if self.bodies > 1:
            sentences.append(f"The model has {self.bodies:,} separate bodies.")
        return sentences


def _count(number: int, singular: str, plural: str | None = None) -> str:
    return f"{number:,} {singular if number == 1 else plural or singular + 's'}"


@dataclass(frozen=True)
class PlacedPart:
    """Where one input part went on the bed.

    offset_mm: translation added to the part's coordinates (after unit conversion, scaling and
    rotation); size_mm: its bounding-box size as printed; rotation_deg: the turn applied first, about
    the part's bounding-box centre, as angles about X, then Y, then Z (extrinsic), in degrees.
    """

    name: str
    triangles: int
    offset_mm: tuple[float, float, float]
    size_mm: tuple[float, float, float]
    rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class LoadedModel:
    """Every input part repaired, placed on the bed and joined into one mesh.

    cloud: for a point-cloud input, its samples with outward normals, placed like the mesh (the mesh
    is then the closed surface made from them).
    """

    mesh: Mesh
    parts: tuple[PlacedPart, ...]
    repairs: MeshRepairs
    warnings: tuple[str, ...]
    cloud: PointCloud | None = None


@dataclass(frozen=True)
class ModelPart:
    """One input part after reading and repair, in its file's own orientation, not yet placed.

    cloud: a point-cloud input's cleaned samples with outward normals; its ``mesh`` is then the
    closed surface reconstructed from them (``fiveaxis.reconstruct``).
    """

    name: str
    mesh: Mesh
    repairs: MeshRepairs
    warnings: tuple[str, ...] = ()
    cloud: PointCloud | None = None


@dataclass(frozen=True)
class LoadedParts:
    """The output of ``load_parts``: every part, in input order."""

    parts: tuple[ModelPart, ...]
