"""PNG previews: the z-buffered splat against a brute-force nearest-point reference, and a mesh
splat that covers the mesh's silhouette and paints any colouring like a splat of its samples."""

import numpy as np
import pytest
import torch
from scipy import ndimage

from panohair.extract.mesh import grid_axis, marching_cubes
from panohair.geometry.projection import project_points
from panohair.viewer.previews import mesh_splat, preview_cameras, render_mesh, splat, splat_owners


def nearest_owner(points, camera, s, radius):
    """Per pixel, the nearest point whose footprint covers it, one point at a time."""
    uv, z = project_points(torch.from_numpy(points)[None], camera[None], s)
    uv, z = uv[0].numpy(), z[0].numpy()
    px = np.floor(uv).astype(np.int64)
    owner, depth = np.full(s * s, -1), np.full(s * s, np.inf)
    for i in range(len(points)):
        if not (z[i] > 0 and (px[i] >= 0).all() and (px[i] < s).all()):
            continue
        for dy in range(-radius, radius + 1):
            for dx in range(-radius, radius + 1):
                x, y = px[i, 0] + dx, px[i, 1] + dy
                if 0 <= x < s and 0 <= y < s and z[i] < depth[y * s + x]:
                    depth[y * s + x], owner[y * s + x] = z[i], i
    return owner


@pytest.mark.parametrize("radius", [0, 1, 2])
def test_splat_owner_is_the_nearest_covering_point(radius):
    rng = np.random.default_rng(radius)
    # a wide cloud: some points project off the image, some lie behind the camera (z ≤ 0)
    points = rng.uniform(-0.6, 0.6, (2000, 3)).astype(np.float32)
    points[:50] = rng.uniform(-3.0, 3.0, (50, 3))
    camera = preview_cameras(4)[1]
    points[50:60] = 2.0 * camera[:16].reshape(4, 4)[:3, 3].numpy()  # past the camera centre
    s = 24
    owner = splat_owners(points, camera, s, radius)
    np.testing.assert_array_equal(owner, nearest_owner(points, camera, s, radius))
    assert (owner >= 0).mean() > 0.5 and (radius > 0 or (owner < 0).any())
    colours = rng.uniform(0, 1, (len(points), 3)).astype(np.float32)
    img = splat(points, colours, camera, s, radius, background=0.25).reshape(-1, 3)
    np.testing.assert_array_equal(img[owner >= 0], colours[owner[owner >= 0]])
    assert (img[owner < 0] == 0.25).all()


def test_equal_depths_go_to_the_lower_index():
    camera = preview_cameras(4)[0]
    points = np.zeros((3, 3), np.float32)
    owner = splat_owners(points, camera, 16, radius=1)
    assert set(owner[owner >= 0]) == {0} and (owner >= 0).sum() == 9


def sphere(radius=0.25, n=48):
    ax = grid_axis(n, 0.35)
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    return marching_cubes(np.sqrt(x * x + y * y + z * z) - radius, 0.35)


def test_mesh_splat_covers_the_silhouette_and_nothing_else():
    v, f = sphere()
    camera = preview_cameras(4)[2]
    s = 128
    hit = (mesh_splat(v, f, camera, s).owner >= 0).reshape(s, s)
    # the silhouette from a dense sampling of the sphere itself
    dirs = np.random.default_rng(0).normal(size=(400_000, 3))
    surface = (0.25 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)).astype(np.float32)
    silhouette = (splat_owners(surface, camera, s, radius=0) >= 0).reshape(s, s)
    assert silhouette.sum() > 2000
    assert hit[ndimage.binary_erosion(silhouette, iterations=1)].all()  # closed-looking: no holes
    # and reaches past it by no more than its 5 × 5 footprint (+ 1 px for marching cubes' chords)
    assert not hit[~ndimage.binary_dilation(silhouette, np.ones((3, 3), bool), iterations=3)].any()
    assert hit[~ndimage.binary_dilation(silhouette, np.ones((3, 3), bool), iterations=1)].any()


def test_one_mesh_splat_paints_each_colouring_as_a_splat_of_its_samples():
    v, f = sphere(n=24)
    camera = preview_cameras(4)[1]
    drawn = mesh_splat(v, f, camera, 64)
    rng = np.random.default_rng(1)
    for colours in (None, rng.uniform(0, 1, (len(v), 3)).astype(np.float32)):
        base = np.full((len(v), 3), 0.8, np.float32) if colours is None else colours
        lit = base * drawn.shade[:, None]
        samples = np.concatenate([v[drawn.vertex], v[f].mean(1)])
        expected = splat(samples, np.concatenate([lit[drawn.vertex], lit[f].mean(1)]), camera, 64, radius=2)
        np.testing.assert_array_equal(drawn.image(colours), expected)
        np.testing.assert_array_equal(render_mesh(v, f, camera, 64, colours=colours), expected)
    # the facing test keeps the near half of the sphere's vertices and drops the far one
    assert 0.4 < len(drawn.vertex) / len(v) < 0.65
    assert (render_mesh(v, f[:0], camera, 32) == 1.0).all()
