"""The reconstructed surface keeps its largest body: specks a stray normal made are dropped."""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import pytest

from pentaslice.fiveaxis.reconstruct import _largest_body
from pentaslice.geometry.types import Mesh


def _mesh(solid: mf.Manifold) -> Mesh:
    m = solid.to_mesh64()
    return Mesh(np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts, dtype=np.int64))


def _volume(mesh: Mesh) -> float:
    tri = mesh.triangles
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()) / 6.0


def test_the_largest_body_is_kept_whole_and_the_specks_dropped() -> None:
    part = mf.Manifold.cylinder(20.0, 6.0, circular_segments=48)
    speck = mf.Manifold.sphere(1.0, 16).translate((30.0, 0.0, 5.0))
    other = mf.Manifold.cube((2.0, 2.0, 2.0)).translate((-30.0, 0.0, 0.0))
    both = _mesh(part + speck + other)
    kept = _largest_body(both)
    assert _volume(kept) == pytest.approx(part.volume(), rel=1e-9)
    assert kept.vertices[:, 0].max() < 7.0 and kept.vertices[:, 0].min() > -7.0
    assert kept.faces.max() == len(kept.vertices) - 1


def test_a_single_body_comes_back_as_it_was() -> None:
    alone = _mesh(mf.Manifold.cube((3.0, 4.0, 5.0)))
    assert _largest_body(alone) is alone
