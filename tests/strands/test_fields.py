"""panohair.strands.fields.surface_distance: a distance whatever the steepness of the field."""

import numpy as np
import torch

from panohair.extract.mesh import grid_axis
from panohair.strands.fields import OrientationField, surface_distance


def test_surface_distance_is_the_distance_to_the_zero_set_for_any_gradient():
    # A sphere of radius 0.3 whose field is k·(|x| − r): |field| is a distance only for k = 1.
    ax = grid_axis(61, 0.5)
    h = float(ax[1] - ax[0])
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    true = (np.sqrt(x**2 + y**2 + z**2) - 0.3).astype(np.float32)
    unit = surface_distance(true, h)
    assert unit.shape == true.shape and unit.dtype == np.float32 and (unit >= 0).all()
    err = np.abs(unit - np.abs(true))
    assert err.max() < h and np.median(err) < 0.1 * h  # sub-voxel everywhere
    for k in (0.3, 12.0):
        assert np.abs(surface_distance(k * true, h) - unit).max() < 1e-3 * h  # steepness-free
        assert np.abs(np.abs(k * true) - np.abs(true)).max() > 10 * h  # unlike |field|


def test_surface_distance_without_a_surface_is_the_lattice_diagonal():
    d = surface_distance(np.ones((4, 5, 6), np.float32), 0.1)
    assert np.allclose(d, 0.1 * np.sqrt(4**2 + 5**2 + 6**2))


def _orientation_one_corner_at_a_time(field: OrientationField, points, reference):
    """The sampling as first written: each corner gathered and added in turn (the reference)."""
    dims = torch.tensor(field.vectors.shape[:3])
    f = (points - field.origin) / field.spacing
    f = torch.minimum(f.clamp_min(0), (dims - 1).to(f))
    i0 = torch.minimum(f.floor().long(), dims - 2).clamp_min(0)
    w = f - i0.to(f)
    out = torch.zeros_like(points)
    for corner in range(8):
        o = torch.tensor([(corner >> 2) & 1, (corner >> 1) & 1, corner & 1])
        idx = i0 + o
        v = field.vectors[idx[:, 0], idx[:, 1], idx[:, 2]]
        sign = torch.where((v * reference).sum(-1, keepdim=True) < 0, -1.0, 1.0)
        out = out + torch.prod(torch.where(o.bool(), w, 1 - w), dim=-1, keepdim=True) * sign * v
    empty = out.norm(dim=-1, keepdim=True) < 1e-6
    return torch.nn.functional.normalize(torch.where(empty, reference, out), dim=-1, eps=1e-12)


def test_orientation_sampling_is_the_corner_by_corner_interpolation_to_the_bit():
    """Random sign-arbitrary line vectors with an empty region, points inside, on the border and
    outside the lattice: the gathered sampling equals the one-corner-at-a-time sum exactly, and
    agrees in sign with the reference."""
    g = torch.Generator().manual_seed(3)
    vectors = torch.nn.functional.normalize(torch.randn(7, 5, 6, 3, generator=g), dim=-1)
    vectors[:2, :2] = 0.0  # off the band: no direction
    field = OrientationField(vectors, torch.tensor([0.1, -0.2, 0.3]), 0.05)
    points = field.origin + torch.rand(3000, 3, generator=g) * torch.tensor([0.4, 0.3, 0.35]) - 0.05
    reference = torch.randn(3000, 3, generator=g)
    got = field(points, reference)
    assert torch.equal(got, _orientation_one_corner_at_a_time(field, points, reference))
    assert ((got * reference).sum(-1) >= -1e-6).all()


def test_orientation_sampling_in_chunks_is_the_same_to_the_bit():
    """Points taken a few at a time (the bound on the corner tensors' memory, ragged last chunk
    included) give exactly the directions of one pass."""
    g = torch.Generator().manual_seed(4)
    vectors = torch.nn.functional.normalize(torch.randn(6, 7, 5, 3, generator=g), dim=-1)
    field = OrientationField(vectors, torch.tensor([-0.1, 0.0, 0.2]), 0.04)
    points = field.origin + torch.rand(1001, 3, generator=g) * 0.25
    reference = torch.randn(1001, 3, generator=g)
    whole = field(points, reference, chunk=4096)
    assert torch.equal(field(points, reference, chunk=64), whole)
    assert torch.equal(field(points, reference, chunk=1), whole)
