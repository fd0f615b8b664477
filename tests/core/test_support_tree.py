"""grow_tree: tree support branches from tips under overhangs down to the bed, on small box parts."""

from __future__ import annotations

import manifold3d
import numpy as np
import pytest

from pentaslice.geometry.raycast import SortedHits, cast_grid
from pentaslice.geometry.types import Mesh
from pentaslice.stages.supports.tree import grow_tree
from pentaslice.supports import TreeBranches
from pentaslice_contracts.settings import SupportSettings

Box = tuple[tuple[float, float, float], tuple[float, float, float]]
"""(min corner, max corner) mm."""

LAYER_MM = 0.2


def mesh_of(boxes: list[Box]) -> Mesh:
    shape = manifold3d.Manifold()
    for low, high in boxes:
        size = tuple(h - lo for lo, h in zip(low, high, strict=True))
        shape = shape + manifold3d.Manifold.cube(size).translate(low)
    out = shape.to_mesh()
    return Mesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts))


def rays_of(mesh: Mesh, settings: SupportSettings) -> SortedHits:
    return cast_grid(mesh.vertices, mesh.faces, np.array([0.0, 0.0, 1.0]), settings.resolution_mm, np.eye(3)).sorted()


def lattice(x: np.ndarray, y: np.ndarray, z: float) -> np.ndarray:
    gx, gy = np.meshgrid(x, y)
    return np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)])


# A table: a 30 x 30 top on one corner leg, with a separate block standing under the middle of the top.
TABLE: list[Box] = [
    ((-15, -15, 20), (15, 15, 24)),
    ((9, 9, 0), (15, 15, 20)),
    ((-4, -4, 0), (4, 4, 10)),
]
# Tips under the top, 0.2 mm (the Z gap) below it, kept 3 mm off the leg.
_grid = np.arange(-13.5, 13.6, 2.5)
TABLE_TIPS = np.array([t for t in lattice(_grid, _grid, 19.8) if not (t[0] > 6 and t[1] > 6)])

# A shelf: a base plate and a top plate joined by a wall at +x; open on the other three sides.
SHELF: list[Box] = [
    ((-20, -20, 0), (20, 20, 4)),
    ((16, -20, 4), (20, 20, 14)),
    ((-20, -20, 14), (20, 20, 18)),
]


def discs(tree: TreeBranches, z: float) -> tuple[np.ndarray, np.ndarray]:
    """Centres (d, 2) and radii (d,) of the cut of every segment spanning height z."""
    lo, up = tree.lower, tree.upper
    span = (lo[:, 2] <= z) & (up[:, 2] >= z) & (up[:, 2] > lo[:, 2])
    t = (z - lo[span, 2]) / (up[span, 2] - lo[span, 2])
    centre = lo[span, :2] + t[:, None] * (up[span, :2] - lo[span, :2])
    radius = tree.lower_radius_mm[span] + t * (tree.upper_radius_mm[span] - tree.lower_radius_mm[span])
    return centre, radius


def box_distance(centre: np.ndarray, z: float, boxes: list[Box]) -> np.ndarray:
    """(d,) mm from each point at height z to the nearest box cut by that height (inf for none)."""
    best = np.full(len(centre), np.inf)
    for low, high in boxes:
        if not low[2] <= z <= high[2]:
            continue
        dx = np.maximum.reduce([low[0] - centre[:, 0], np.zeros(len(centre)), centre[:, 0] - high[0]])
        dy = np.maximum.reduce([low[1] - centre[:, 1], np.zeros(len(centre)), centre[:, 1] - high[1]])
        best = np.minimum(best, np.hypot(dx, dy))
    return best


def ends(tree: TreeBranches) -> tuple[np.ndarray, np.ndarray]:
    """Lower ends that continue into another segment (bool (b,)), and upper ends that start a chain."""
    up = np.round(tree.upper, 6)
    lo = np.round(tree.lower, 6)
    uppers = {tuple(p) for p in up}
    lowers = {tuple(p) for p in lo}
    continues = np.array([tuple(p) in uppers for p in lo])
    starts = np.array([tuple(p) not in lowers for p in up])
    return continues, starts


@pytest.fixture(scope="module")
def table_tree() -> tuple[TreeBranches, int, SupportSettings]:
    settings = SupportSettings(mode="buildplate", style="tree")
    tree, dropped = grow_tree(TABLE_TIPS, rays_of(mesh_of(TABLE), settings), settings, LAYER_MM)
    return tree, dropped, settings


def test_every_branch_goes_from_a_tip_down_to_the_bed(table_tree: tuple[TreeBranches, int, SupportSettings]) -> None:
    tree, dropped, settings = table_tree
    assert dropped == 0 and len(tree) > 0
    assert np.all(tree.upper[:, 2] >= tree.lower[:, 2])
    continues, starts = ends(tree)
    # Every lower end either rests on the bed or is where the next segment starts.
    assert np.all(continues | (np.abs(tree.lower[:, 2]) < 1e-9))
    # Chains start at the tips only, and every tip starts one, thin.
    tip_keys = {tuple(p) for p in np.round(TABLE_TIPS, 6)}
    assert {tuple(p) for p in np.round(tree.upper[starts], 6)} == tip_keys
    assert np.allclose(tree.upper_radius_mm[starts], settings.tree_tip_diameter_mm / 2)
    assert np.all(tree.lower_radius_mm <= settings.tree_max_diameter_mm / 2 + 1e-9)


def test_branches_lean_no_more_than_the_branch_angle(table_tree: tuple[TreeBranches, int, SupportSettings]) -> None:
    tree, _, settings = table_tree
    run = np.linalg.norm(tree.upper[:, :2] - tree.lower[:, :2], axis=1)
    rise = tree.upper[:, 2] - tree.lower[:, 2]
    assert np.all(run <= rise * np.tan(np.radians(settings.tree_branch_angle_deg)) + 1e-9)
    assert run.max() > 0.5  # they do lean: around the block and towards each other


def test_branches_keep_clear_of_the_part(table_tree: tuple[TreeBranches, int, SupportSettings]) -> None:
    tree, _, settings = table_tree
    nearest = np.inf
    for z in np.arange(0.1, 19.8, 0.1):
        centre, radius = discs(tree, float(z))
        if len(centre):
            nearest = min(nearest, float((box_distance(centre, float(z), TABLE) - radius).min()))
    # The XY gap, less up to one ray cell where between two rays the part's side lies.
    assert nearest >= settings.xy_gap_mm - settings.resolution_mm
    assert nearest < 3.0  # some branch had to pass the block or the leg


def test_every_disc_rests_on_the_one_below(table_tree: tuple[TreeBranches, int, SupportSettings]) -> None:
    tree, _, _ = table_tree
    for z in np.arange(LAYER_MM * 1.5, 19.8, LAYER_MM):
        centre, radius = discs(tree, float(z))
        below, below_radius = discs(tree, float(z) - LAYER_MM)
        gap = np.linalg.norm(centre[:, None, :] - below[None, :, :], axis=2)
        assert np.all((gap < radius[:, None] + below_radius[None, :]).any(axis=1)), f"disc in the air at z={z:.1f}"


def test_branches_merge_into_fewer_thicker_trunks(table_tree: tuple[TreeBranches, int, SupportSettings]) -> None:
    tree, _, settings = table_tree
    on_bed = np.abs(tree.lower[:, 2]) < 1e-9
    assert on_bed.sum() <= len(TABLE_TIPS) / 4
    assert tree.lower_radius_mm[on_bed].max() > settings.tree_tip_diameter_mm / 2
    # Less cross-section at the bed than one twig per tip would have.
    area = np.pi * float((tree.lower_radius_mm[on_bed] ** 2).sum())
    assert area < 0.5 * len(TABLE_TIPS) * np.pi * (settings.tree_tip_diameter_mm / 2) ** 2


def test_shelf_tips_with_no_way_to_the_bed_drop_or_land_on_the_part() -> None:
    # Tips over the middle of the base plate cannot lean out past its edge in the 9.8 mm above it;
    # the one near the open edge can.
    middle = lattice(np.arange(-6.0, 6.1, 3.0), np.arange(-6.0, 6.1, 3.0), 13.8)
    edge = np.array([[-18.5, 0.0, 13.8]])
    tips = np.vstack([middle, edge])
    for mode in ("buildplate", "everywhere"):
        settings = SupportSettings(mode=mode, style="tree")
        tree, dropped = grow_tree(tips, rays_of(mesh_of(SHELF), settings), settings, LAYER_MM)
        continues, _ = ends(tree)
        stops = tree.lower[~continues]
        if mode == "buildplate":
            assert dropped == len(middle)
            assert len(stops) == 1 and abs(stops[0, 2]) < 1e-9 and stops[0, 0] < -20.0
        else:
            assert dropped == 0
            on_plate = np.abs(stops[:, 2] - 4.0) < 1e-6
            assert np.all(on_plate | (np.abs(stops[:, 2]) < 1e-9)) and on_plate.any()
            assert np.all(np.abs(stops[on_plate, :2]).max(axis=1) < 20.0)  # standing on the plate
            assert (np.abs(stops[:, 2]) < 1e-9).sum() == 1


def test_no_tips_no_tree() -> None:
    settings = SupportSettings(style="tree")
    tree, dropped = grow_tree(np.zeros((0, 3)), rays_of(mesh_of(TABLE), settings), settings, LAYER_MM)
    assert len(tree) == 0 and dropped == 0


def test_a_tip_over_open_bed_is_one_straight_column() -> None:
    settings = SupportSettings(style="tree", mode="buildplate")
    tree, dropped = grow_tree(np.array([[-13.5, -13.5, 19.8]]), rays_of(mesh_of(TABLE), settings), settings, LAYER_MM)
    assert dropped == 0
    assert len(tree) <= 3  # the tip's first stretch, then one straight run (its radius grows linearly)
    assert np.allclose(tree.lower[np.argmin(tree.lower[:, 2])], [-13.5, -13.5, 0.0], atol=settings.resolution_mm)
