"""Gabor orientation maps: kernels, DoG, angle recovery, confidence, back-ends, invariances.

Measured values behind the bounds (float32 unless said, interior pixels):
- stripes at 4.35 px, 48² images, all 180 angles: 168 angles exact in median, the other 12 off
  by exactly one bin (kernel-support jumps, see the module doc); median confidence 0.881–0.886;
- white noise, 4 × 128²: median confidence 0.25, 2.5 % of pixels above CONFIDENCE_THRESHOLD;
- torch vs OpenCV reference on a 96² natural-ish image: 99.98 % same bin in float32, 100 % and
  |ΔV| ~ 1e-15 in float64.
"""

import math

import numpy as np
import pytest
import scipy.ndimage as ndi
import torch
from skimage.filters import difference_of_gaussians as sk_dog
from skimage.filters import gabor_kernel

from panohair.errors import InputError
from panohair.supervision.gabor import (
    CONFIDENCE_THRESHOLD,
    angular_distance,
    confidence_from_variance,
    difference_of_gaussians,
    flat_variance,
    gabor_kernels,
    orientation_map,
    orientation_map_reference,
    to_grey,
)

F_STRIPES = 0.23  # wavelength 4.35 px, the filters' own
SIZE, MARGIN = 48, 12


def stripes(deg, size=SIZE, f=F_STRIPES, phase=0.0, dtype=torch.float64):
    """I = cos(2π f (x cos θ − y sin θ) + phase): stripes along (sin θ, cos θ), x = column."""
    y, x = torch.meshgrid(torch.arange(size, dtype=dtype), torch.arange(size, dtype=dtype),
                          indexing="ij")
    t = math.radians(deg)
    return torch.cos(2 * math.pi * f * (x * math.cos(t) - y * math.sin(t)) + phase)


def bin_error(index, true_bin, k=180):
    """π-ambiguous error in bins (degrees for K = 180), exact integers."""
    e = (index - true_bin).abs()
    return torch.minimum(e, k - e)


def natural_image(size=96, seed=0):
    """Smoothed noise + wavy stripes + a little white noise: a varied but structured image."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[:size, :size].astype(np.float64)
    smooth = ndi.gaussian_filter(rng.normal(size=(size, size)), 2) * 3
    wave = np.cos(2 * np.pi * 0.2 * (x * np.cos(0.7) - y * np.sin(0.7) + 3 * np.sin(y / 15)))
    return 0.5 * wave + smooth + 0.1 * rng.normal(size=(size, size))


@pytest.fixture(scope="module")
def all_angles():
    """Orientation maps of 180 stripe images (0°…179°), computed in three batches."""
    phases = torch.linspace(0, 2 * math.pi, 180)
    imgs = torch.stack([stripes(d, phase=float(phases[d])) for d in range(180)])[:, None].float()
    parts = [orientation_map(imgs[i:i + 60]) for i in range(0, 180, 60)]
    sl = (slice(None), slice(MARGIN, -MARGIN), slice(MARGIN, -MARGIN))
    return (torch.cat([p.index for p in parts])[sl], torch.cat([p.confidence for p in parts])[sl])


# ---------------------------------------------------------------------------------------------
# Building blocks against scikit-image / SciPy


def test_kernels_equal_skimage_real_part_centred_in_17x17():
    k64 = gabor_kernels(dtype=torch.float64).numpy()
    assert k64.shape == (180, 1, 17, 17)
    for k in range(180):
        g = gabor_kernel(0.23, theta=math.pi - k * math.pi / 180, sigma_x=1.8, sigma_y=2.4,
                         n_stds=3).real
        h, w = g.shape
        ref = np.zeros((17, 17))
        ref[8 - h // 2:8 + h // 2 + 1, 8 - w // 2:8 + w // 2 + 1] = g
        np.testing.assert_allclose(k64[k, 0], ref, rtol=0, atol=1e-15)
    # 17 × 13 at θ = 0 (rows × columns), 13 × 17 at 90°
    assert (np.abs(k64[0, 0]) > 0).any(axis=1).sum() == 17
    assert (np.abs(k64[0, 0]) > 0).any(axis=0).sum() == 13
    assert (np.abs(k64[90, 0]) > 0).any(axis=0).sum() == 17
    k32 = gabor_kernels()
    assert k32.dtype == torch.float32
    np.testing.assert_allclose(k32.numpy(), k64, atol=1e-8)
    # point symmetry, which makes correlation (conv2d, filter2D) equal convolution
    np.testing.assert_array_equal(k64, k64[:, :, ::-1, ::-1])


def test_kernels_too_small_a_size_is_refused():
    with pytest.raises(InputError):
        gabor_kernels(size=13)


@pytest.mark.parametrize("shape", [(2, 1, 70, 90), (1, 1, 20, 31)])  # the second: radius 40 > size
def test_dog_equals_scipy_and_skimage(shape):
    img = np.random.default_rng(1).normal(size=shape) * 7 + 3
    got = difference_of_gaussians(torch.from_numpy(img)).numpy()
    for i in range(shape[0]):
        ref_sk = sk_dog(img[i, 0], 0.4, 10)
        ref_sp = (ndi.gaussian_filter(img[i, 0], 0.4, mode="nearest", truncate=4.0)
                  - ndi.gaussian_filter(img[i, 0], 10, mode="nearest", truncate=4.0))
        np.testing.assert_allclose(got[i, 0], ref_sk, atol=1e-12)
        np.testing.assert_allclose(got[i, 0], ref_sp, atol=1e-12)
    got32 = difference_of_gaussians(torch.from_numpy(img).float()).numpy()
    np.testing.assert_allclose(got32, got, atol=1e-4)


def test_grey_weights_and_rgb_equals_its_grey():
    rgb = torch.rand(2, 3, 40, 40, generator=torch.Generator().manual_seed(2))
    grey = to_grey(rgb)
    assert grey.shape == (2, 1, 40, 40)
    expected = 0.2989 * rgb[:, :1] + 0.5870 * rgb[:, 1:2] + 0.1140 * rgb[:, 2:]
    torch.testing.assert_close(grey, expected)
    a, b = orientation_map(rgb), orientation_map(grey)
    assert torch.equal(a.index, b.index)
    torch.testing.assert_close(a.confidence, b.confidence)


# ---------------------------------------------------------------------------------------------
# Angles


def test_stripe_generator_is_along_sin_cos_theta():
    for deg in (0, 37, 90, 143):
        t = math.radians(deg)
        img = stripes(deg, size=64)
        # constant along (dx, dy) = (sin θ, cos θ); period 1/f along (cos θ, −sin θ)
        y, x = np.mgrid[:64, :64].astype(np.float64)
        def at(xx, yy):
            return np.cos(2 * np.pi * F_STRIPES * (xx * math.cos(t) - yy * math.sin(t)))
        np.testing.assert_allclose(img.numpy(), at(x, y), atol=1e-12)
        along = at(x + 5 * math.sin(t), y + 5 * math.cos(t))
        np.testing.assert_allclose(along, at(x, y), atol=1e-12)
        assert np.abs(at(x + 0.5 / F_STRIPES * math.cos(t), y - 0.5 / F_STRIPES * math.sin(t))
                      + at(x, y)).max() < 1e-12


def test_every_angle_in_1_degree_steps_is_recovered(all_angles):
    index, _ = all_angles
    err = bin_error(index.flatten(1), torch.arange(180).view(-1, 1))  # (180, pixels), degrees
    med = err.median(dim=1).values
    bad = torch.nonzero(med > 1).flatten().tolist()
    assert med.max() <= 1, f"angles with median error > 1°: {bad}"
    # all but the few kernel-support jumps are exact (measured 168 of 180)
    assert (med == 0).sum() >= 160
    # and the π-ambiguous radian error agrees with the bin error
    theta = index.double() * math.pi / 180
    truth = torch.deg2rad(torch.arange(180.0, dtype=torch.float64)).view(-1, 1, 1)
    rad = angular_distance(theta, truth)
    torch.testing.assert_close(torch.rad2deg(rad).flatten(1), err.double())


@pytest.mark.parametrize("deg", [0, 30, 60, 90, 120, 150, 7, 101])
def test_reference_path_recovers_stripes(deg):
    res = orientation_map_reference(stripes(deg, phase=0.4).numpy())
    idx = torch.from_numpy(res.index[MARGIN:-MARGIN, MARGIN:-MARGIN])
    assert bin_error(idx, deg).median() <= 1
    assert np.median(res.confidence[MARGIN:-MARGIN, MARGIN:-MARGIN]) > 0.85


# ---------------------------------------------------------------------------------------------
# Confidence


def test_confidence_separates_stripes_from_noise(all_angles):
    _, conf = all_angles
    per_angle = conf.flatten(1).median(dim=1).values
    assert per_angle.min() > 0.85  # measured 0.881
    assert (conf > CONFIDENCE_THRESHOLD).float().mean() > 0.99  # measured 1.0
    noise = torch.rand(4, 1, 128, 128, generator=torch.Generator().manual_seed(3))
    cn = orientation_map(noise).confidence
    assert cn.median() < 0.3  # measured 0.25
    assert (cn > CONFIDENCE_THRESHOLD).float().mean() < 0.05  # measured 0.025
    assert (cn > 0.85).float().mean() < 1e-3  # stripes' level is never reached by noise


def test_confidence_definition_and_flat_limits():
    v_flat = flat_variance(180)
    assert abs(v_flat - math.pi**2 / 12) < 1e-3
    v = torch.tensor([0.0, v_flat / 2, v_flat, 2.0])
    torch.testing.assert_close(confidence_from_variance(v), torch.tensor([1.0, 0.5, 0.0, 0.0]))
    const = torch.full((1, 3, 32, 40), 0.7)
    res = orientation_map(const)
    assert torch.all(res.confidence == 0) and torch.all(res.theta == 0)
    assert torch.allclose(res.variance, torch.tensor(v_flat))


# ---------------------------------------------------------------------------------------------
# Back-ends and invariances


def test_torch_path_equals_opencv_reference():
    img = natural_image()
    ref = orientation_map_reference(img, return_responses=True)
    x = torch.from_numpy(img)[None, None]
    r32 = orientation_map(x.float())
    assert (r32.index[0].numpy() == ref.index).mean() >= 0.99  # measured 0.9998
    r64 = orientation_map(x, return_responses=True)
    np.testing.assert_allclose(r64.responses[0].numpy(), ref.responses, rtol=1e-9, atol=1e-12)
    assert (r64.index[0].numpy() == ref.index).mean() >= 0.999
    np.testing.assert_allclose(r64.variance[0].numpy(), ref.variance, atol=1e-9)
    np.testing.assert_allclose(r64.confidence[0].numpy(), ref.confidence, atol=1e-9)
    assert r64.theta.dtype == torch.float64 and r32.theta.dtype == torch.float32


@pytest.mark.parametrize("shape", [(40, 256), (5, 7)])
def test_reference_and_torch_wrap_borders_on_wide_and_tiny_images(shape):
    """Periodic borders: OpenCV's own BORDER_WRAP in filter2D is wrong once a side is >= 250
    px (5.1.0), so the reference pads explicitly; a tiny image wraps more than once."""
    img = np.random.default_rng(4).normal(size=shape)
    ref = orientation_map_reference(img, return_responses=True)
    for method in ("direct", "fft"):
        got = orientation_map(torch.from_numpy(img)[None, None], method=method,
                              return_responses=True)
        np.testing.assert_allclose(got.responses[0].numpy(), ref.responses, atol=1e-12)
    # and both equal SciPy's periodic correlation with one kernel
    k = gabor_kernels(dtype=torch.float64)[37, 0].numpy()
    dog = difference_of_gaussians(torch.from_numpy(img)[None, None])[0, 0].numpy()
    np.testing.assert_allclose(ref.responses[37], np.abs(ndi.correlate(dog, k, mode="grid-wrap")),
                               atol=1e-12)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_direct_and_fft_and_band_sizes_agree(dtype):
    imgs = torch.from_numpy(np.stack([natural_image(72, seed=s) for s in range(3)]))[:, None]
    imgs = imgs.to(dtype)
    base = orientation_map(imgs, method="direct", max_chunk_bytes=2**30, return_responses=True)
    tol = 1e-4 if dtype == torch.float32 else 1e-10
    # tiny budgets force bands of rows (and the FFT's linear halo mode), huge ones whole images
    for method, budget in [("direct", 1), ("direct", 2**20), ("fft", 1), ("fft", 2**30)]:
        other = orientation_map(imgs, method=method, max_chunk_bytes=budget, return_responses=True)
        scale = base.responses.abs().max()
        assert (other.responses - base.responses).abs().max() <= tol * scale, (method, budget)
        assert (other.index == base.index).float().mean() >= 0.999, (method, budget)
        close = other.index == base.index
        torch.testing.assert_close(other.variance[close], base.variance[close], atol=tol, rtol=0)


def test_invariant_to_affine_intensity_maps():
    img = torch.from_numpy(natural_image(80, seed=5))[None, None]
    img = (img - img.min()) / (img.max() - img.min())  # [0, 1]
    base64 = orientation_map(img)
    base32 = orientation_map(img.float())
    for a, b in [(255.0, 0.0), (2.0, -1.0), (-3.0, 100.0), (1e-3, 5.0)]:
        r64 = orientation_map(a * img + b)
        assert torch.equal(r64.index, base64.index)
        torch.testing.assert_close(r64.confidence, base64.confidence, atol=1e-9, rtol=0)
        r32 = orientation_map((a * img + b).float())
        assert (r32.index == base32.index).float().mean() >= 0.99
        assert (r32.confidence - base32.confidence).abs().median() < 1e-3
    # uint8 input (a quantised image) equals its float version
    q = (img * 255).round().to(torch.uint8)
    assert torch.equal(orientation_map(q).index, orientation_map(q.float() / 255).index)


def test_bad_inputs_are_refused():
    with pytest.raises(InputError):
        orientation_map(torch.rand(3, 32, 32))
    with pytest.raises(InputError):
        orientation_map(torch.rand(1, 2, 32, 32))
    with pytest.raises(InputError):
        orientation_map(torch.rand(1, 1, 32, 32), method="winograd")
    with pytest.raises(InputError):
        difference_of_gaussians(torch.rand(1, 3, 8, 8))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu():
    imgs = np.stack([natural_image(64, seed=s) for s in range(2)])
    imgs = torch.from_numpy(imgs)[:, None].float()
    cpu = orientation_map(imgs)
    for method in ("direct", "fft"):
        gpu = orientation_map(imgs.cuda(), method=method)
        assert gpu.theta.device.type == "cuda"
        assert (gpu.index.cpu() == cpu.index).float().mean() >= 0.999
