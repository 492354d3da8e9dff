import numpy as np
import pytest
import torch

from panohair.student.trigrid import backbone_to_trigrid, sample_trigrid, sampling_layout


def _trilinear_zero_pad(vol: np.ndarray, coord: np.ndarray) -> np.ndarray:
    """Hand-written trilinear sample of vol (C, D, H, W) at grid coord (W, H, D) in [-1, 1] units,
    align_corners=False, zero outside: the texel centre i sits at g = (2i + 1)/n - 1."""
    c, d, h, w = vol.shape
    idx = [(coord[k] + 1) * n / 2 - 0.5 for k, n in enumerate((w, h, d))]
    i0 = [int(np.floor(v)) for v in idx]
    out = np.zeros(c)
    for corner in range(8):
        off = [(corner >> k) & 1 for k in range(3)]
        ii = [i0[k] + off[k] for k in range(3)]
        wgt = np.prod([(idx[k] - i0[k]) if off[k] else (1 - (idx[k] - i0[k])) for k in range(3)])
        if 0 <= ii[0] < w and 0 <= ii[1] < h and 0 <= ii[2] < d:
            out += wgt * vol[:, ii[2], ii[1], ii[0]]
    return out


def test_matches_hand_built_reference_inside_and_outside_the_box():
    rng = np.random.default_rng(0)
    grid = rng.normal(size=(1, 3, 4, 3, 5, 6)).astype(np.float64)
    pts = rng.uniform(-0.8, 0.8, size=(1, 300, 3))  # many points outside [-0.5, 0.5]
    got = sample_trigrid(torch.from_numpy(grid), torch.from_numpy(pts)).numpy()[0]
    g = 2 * pts[0]
    axes = ((0, 1, 2), (0, 2, 1), (1, 2, 0))  # PanoHead's plane order, written out again here
    ref = np.stack(
        [np.mean([_trilinear_zero_pad(grid[0, p], g[m, list(axes[p])]) for p in range(3)], axis=0)
         for m in range(len(g))]
    )
    np.testing.assert_allclose(got, ref, atol=1e-10)
    outside = (np.abs(pts[0]) > 0.5).any(-1)
    assert outside.mean() > 0.5


def test_texel_centre_reads_that_texel_on_each_plane():
    n, d = 8, 3
    grid = torch.zeros(1, 3, 1, d, n, n, dtype=torch.float64)
    # A single texel on plane 1 (XZ, depth along y): W index = x, H index = z, D index = y.
    grid[0, 1, 0, 2, 5, 3] = 3.0
    x = (3 + 0.5) / n - 0.5
    z = (5 + 0.5) / n - 0.5
    y = (2 + 0.5) / d - 0.5
    val = sample_trigrid(grid, torch.tensor([[[x, y, z]]], dtype=torch.float64))
    assert val.item() == pytest.approx(1.0)  # 3.0 averaged over three planes
    # The same point with x and z swapped would hit that texel only under EG3D's plane order.
    val_swapped = sample_trigrid(grid, torch.tensor([[[z, y, x]]], dtype=torch.float64))
    assert val_swapped.item() == pytest.approx(0.0)


def test_depth_axis_fades_to_zero_at_two_thirds_and_in_plane_axes_beyond_half():
    grid = torch.ones(1, 3, 1, 3, 256, 256)
    pts = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 0.0, 0.5], [0.0, 0.0, 0.67], [0.0, 0.0, 0.51]]])
    v = sample_trigrid(grid, pts)[0, :, 0]
    assert v[0].item() == pytest.approx(1.0)
    # z = 0.5 lies halfway between the last texel and the zero pad on every axis, depth included.
    assert v[1].item() == pytest.approx(0.5, abs=1e-6)
    # Beyond 0.5 + 1/256 in-plane features vanish; the depth plane persists until 2/3.
    assert v[3].item() == pytest.approx(((2 / 3 - 0.51) * 3) / 3, abs=1e-3)
    assert v[2].item() == pytest.approx(0.0, abs=1e-3)


def test_backbone_channel_layout():
    img = torch.arange(288, dtype=torch.float32).view(1, 288, 1, 1).expand(1, 288, 2, 2)
    tg = backbone_to_trigrid(img)
    assert tg.shape == (1, 3, 32, 3, 2, 2)
    p, c, d = 2, 7, 1
    assert tg[0, p, c, d, 0, 0].item() == 96 * p + 3 * c + d


def test_gradients_reach_points_and_features():
    grid = torch.randn(2, 3, 4, 3, 8, 8, dtype=torch.float64, requires_grad=True)
    pts = (torch.rand(2, 5, 3, dtype=torch.float64) - 0.5).requires_grad_()
    assert torch.autograd.gradcheck(lambda g, p: sample_trigrid(g, p), (grid, pts))


def test_sampling_layout_keeps_values_and_gradients_and_puts_channels_innermost():
    g = torch.Generator().manual_seed(3)
    tg = torch.randn(2, 3, 5, 3, 9, 7, generator=g)
    fast = sampling_layout(tg)
    assert fast.shape == tg.shape and torch.equal(fast, tg)
    assert fast.stride(2) == 1 and fast.permute(0, 1, 3, 4, 5, 2).is_contiguous()
    assert sampling_layout(fast) is fast  # already laid out: no copy
    pts = (torch.rand(2, 50, 3, generator=g) - 0.5) * 1.3
    a = tg.clone().requires_grad_(True)
    b = sampling_layout(a)
    pa, pb = pts.clone().requires_grad_(True), pts.clone().requires_grad_(True)
    fa, fb = sample_trigrid(a, pa), sample_trigrid(b, pb)
    assert torch.allclose(fa, fb, atol=1e-6)
    (ga_t, ga_p) = torch.autograd.grad(fa.square().sum(), (a, pa))
    a2 = tg.clone().requires_grad_(True)
    (gb_t, gb_p) = torch.autograd.grad(sample_trigrid(sampling_layout(a2), pb).square().sum(), (a2, pb))
    assert torch.allclose(ga_t, gb_t, atol=1e-5) and torch.allclose(ga_p, gb_p, atol=1e-4)
    with pytest.raises(ValueError, match="tri-grid"):
        sampling_layout(tg[0])
