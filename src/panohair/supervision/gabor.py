"""Gabor orientation maps with a [0, 1] confidence (the NeuralHaircut recipe, in PyTorch).

Recipe (see ``shared/reference/hair_orientation.md`` §2), for an image I:

1. grey = 0.2989 R + 0.5870 G + 0.1140 B (:func:`to_grey`);
2. band-pass: DoG = G_0.4 ∗ grey − G_10 ∗ grey, scikit-image / SciPy semantics (boundary mode
   ``nearest``, truncate 4, radius int(4σ + 0.5)) (:func:`difference_of_gaussians`);
3. K = 180 real Gabor kernels, bin k ↔ θ_k = kπ/K, scikit-image's definition with f = 0.23,
   σ_x = 1.8, σ_y = 2.4, n_stds = 3 and orientation θ′ = π − θ_k, zero-padded (centred) to a
   common 17 × 17 (:func:`gabor_kernels`);
4. F_k = |DoG ⊛ g_k| with periodic (``wrap``) boundaries;
5. θ* = θ_{k*}, k* = argmax_k F_k; V = Σ_k d(θ*, θ_k)² F_k / Σ_j F_j with the π-periodic distance
   d(a, b) = min(|a − b|, π − |a − b|) (:func:`orientation_map`);
6. confidence c = clamp(1 − V / V_flat, 0, 1) (:func:`confidence_from_variance`).

Angle convention (DESIGN.md): θ ∈ [0, π) is the image direction (sin θ, cos θ), x = column,
y = row pointing down; bin k of the filter bank responds most to strands along (sin θ_k, cos θ_k).

Confidence. V_flat = (1/K) Σ_k d(0, θ_k)² (≈ π²/12 ≈ 0.822 rad²) is the V of a flat response,
where every orientation responds equally: c = 0 means "no preferred orientation", c = 1 means
all response energy sits in the winning bin. Measured (float64, interior pixels):

* clean stripes at the filters' wavelength (4.35 px): c ≈ 0.88 at every angle (the filters'
  angular tuning width keeps it below 1); 0.93 at 2.5–3 px, 0.81 at 6 px, 0.71 at 8 px,
  0.51 at 12 px (wide strands are less orientation-selective at this scale);
* white noise (uniform or Gaussian, 64²–256²): median 0.25; 9 % of pixels above 0.5, 2.5 %
  above 0.6, 0.3 % above 0.7, maximum 0.83 over 0.5 M pixels. Noise is not orientation-free
  at the filters' scale (each patch has a dominant direction by chance), so a threshold must
  sit in the upper tail of the noise distribution, not just above 0;
* stripes plus white noise of standard deviation σ (stripe amplitude 1): median c 0.58 at
  σ = 0.5 (1° median angle error), 0.40 at σ = 1 (3°), 0.28 at σ = 2 (10°).

:data:`CONFIDENCE_THRESHOLD` = 0.6 (V < 0.4 · V_flat ≈ 0.33 rad²): it rejects 97.5 % of pure-noise
pixels and keeps every clean-stripe pixel at wavelengths up to 8 px. This single definition is
what the metrics use for "high-confidence" pixels. The paper's "high-confidence (> 0.2)" is on
a scale it does not define; it is not comparable with ours.

Known property of the recipe: scikit-image's kernel support (2y0+1)×(2x0+1) changes size at a
few angles (e.g. 23°, 34°, 43°/47°, 56°, 67°), and the truncation biases the argmax there by one
bin (1°) on clean stripes; untruncated 17×17 kernels recover every angle exactly. We keep the
recipe as published.

Pixels without signal (Σ_k F_k ≤ 1e-6 · max|grey − mean(grey)|, e.g. a constant image) get
θ = 0, V = V_flat and c = 0.

Intensity range. The DoG is linear and removes constants (its two kernels each sum to 1), so any
affine map a·I + b (a ≠ 0) of the input gives the same θ, V and c: uint8 0–255, [0, 1] or
PanoHead's [−1, 1] images all work. We subtract each image's mean (computed in float64) before
the DoG so that a large offset b costs no float32 precision.

Memory and speed. All K responses of a pixel are needed at once (V needs θ*, which needs all of
them), and 180 maps at 512² are 189 MB in float32 per image. Instead of two passes over chunks
of orientations or fp16 storage, we tile space: the image is processed in bands of rows (with an
8-row periodic halo), all K orientations of a band at once, and the band is reduced to θ*, V, c
immediately — one pass, exact, with peak memory bounded by ``max_chunk_bytes`` (however many
images are in the batch). Two convolution back-ends compute the same thing:

* ``"direct"``: ``conv2d`` on the periodically padded band (kernels are point-symmetric, so
  PyTorch's correlation equals the convolution);
* ``"fft"``: products of spectra, periodic in x with period W and either periodic in y (when a
  band is the whole image) or linear on the halo-padded band.

Measured on 2 shared CPU cores (torch 2.13, oneDNN; benchmarks/gabor.py), per 512² image for the
whole map: direct 0.23–0.31 s, fft 0.40–0.48 s, the float32 OpenCV filter2D loop 1.5–2.0 s.
Direct is therefore the default on every device; on CUDA neither has been timed here (pass
``method="fft"`` to try cuFFT). The direct conv runs in channels_last, whose output is
pixel-major, so the reductions over K read contiguous memory (3× faster on small images).

Reference path: :func:`orientation_map_reference` does the same in NumPy/OpenCV (skimage's
kernels and DoG, one ``cv2.filter2D`` per kernel on a ``BORDER_WRAP``-padded copy; see there why
not filter2D's own BORDER_WRAP) for tests and the benchmark.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from panohair.errors import InputError, require

N_ORIENTATIONS = 180
FREQUENCY = 0.23
SIGMA_X = 1.8
SIGMA_Y = 2.4
N_STDS = 3
KERNEL_SIZE = 17
DOG_SIGMA_LOW = 0.4
DOG_SIGMA_HIGH = 10.0
DOG_TRUNCATE = 4.0
GREY_WEIGHTS = (0.2989, 0.5870, 0.1140)

#: Pixels with confidence above this are "high-confidence" (metrics, L_proj). See module doc.
CONFIDENCE_THRESHOLD = 0.6

#: Default convolution back-end ("direct" or "fft"); the faster one measured on CPU.
DEFAULT_METHOD = "direct"

#: Working memory of one band (responses and temporaries), in bytes, per device type. On CPU,
#: cache-sized bands of ~10 rows at 512² were the fastest measured (8–32 MiB all within noise);
#: on GPUs larger bands keep the device busy (not timed here).
DEFAULT_CHUNK_BYTES = {"cpu": 16 * 2**20, "cuda": 1024 * 2**20}
_OTHER_DEVICE_CHUNK_BYTES = 256 * 2**20

# Bytes of temporaries per response value during a band (responses, |.|, gathered d², product).
_TEMPS_PER_RESPONSE = 4
# Relative floor on Σ_k F_k below which a pixel has no signal (see module doc).
_NO_SIGNAL_FLOOR = 1e-6


@dataclass
class GaborResult:
    """Orientation map of a batch.

    theta: (N, H, W) winning orientation θ* = k*·π/K in [0, π) (0 where there is no signal).
    index: (N, H, W) int64 winning bin k* (degrees for K = 180, as NeuralHaircut's PNGs).
    variance: (N, H, W) V = Σ d(θ*, θ_k)² F_k / Σ F_j in [0, (π/2)²] (rad²); V_flat where no signal.
    confidence: (N, H, W) c = clamp(1 − V/V_flat, 0, 1).
    responses: (N, K, H, W) F_k = |DoG ⊛ g_k|, only when requested (unbounded memory).

    The torch path holds tensors on the input's device; :func:`orientation_map_reference`
    returns the same fields as NumPy arrays of shape (H, W) (responses (K, H, W)).
    """

    theta: Any
    index: Any
    variance: Any
    confidence: Any
    responses: Any = None


# --------------------------------------------------------------------------------------------
# Kernels and the π-periodic distance


def _kernel_half_sizes(theta_prime: float, sigma_x: float, sigma_y: float, n_stds: float):
    """scikit-image's (x0, y0) half-sizes of the Gabor kernel at orientation θ′."""
    ct, st = math.cos(theta_prime), math.sin(theta_prime)
    x0 = math.ceil(max(abs(n_stds * sigma_x * ct), abs(n_stds * sigma_y * st), 1))
    y0 = math.ceil(max(abs(n_stds * sigma_y * ct), abs(n_stds * sigma_x * st), 1))
    return x0, y0


def _kernels_f64(n_orientations: int, frequency: float, sigma_x: float, sigma_y: float,
                 n_stds: float, size: int) -> Tensor:
    require(n_orientations >= 1, f"n_orientations must be >= 1, got {n_orientations}")
    require(size >= 1 and size % 2 == 1, f"kernel size must be odd and positive, got {size}")
    r = size // 2
    tp = [math.pi - k * math.pi / n_orientations for k in range(n_orientations)]
    mask = torch.zeros(n_orientations, size, size, dtype=torch.bool)
    for k, t in enumerate(tp):
        x0, y0 = _kernel_half_sizes(t, sigma_x, sigma_y, n_stds)
        if x0 > r or y0 > r:
            raise InputError(
                f"Gabor kernel at theta'={t:.4f} needs {2 * y0 + 1}x{2 * x0 + 1}, "
                f"more than size={size}"
            )
        mask[k, r - y0:r + y0 + 1, r - x0:r + x0 + 1] = True
    tpt = torch.tensor(tp, dtype=torch.float64).view(-1, 1, 1)
    ct, st = torch.cos(tpt), torch.sin(tpt)
    off = torch.arange(-r, r + 1, dtype=torch.float64)
    y, x = off.view(1, -1, 1), off.view(1, 1, -1)  # y = row offset, x = column offset
    rotx = x * ct + y * st
    roty = -x * st + y * ct
    g = torch.exp(-0.5 * (rotx**2 / sigma_x**2 + roty**2 / sigma_y**2))
    g = g * torch.cos(2 * math.pi * frequency * rotx) / (2 * math.pi * sigma_x * sigma_y)
    return torch.where(mask, g, torch.zeros_like(g)).unsqueeze(1)


def gabor_kernels(n_orientations: int = N_ORIENTATIONS, frequency: float = FREQUENCY,
                  sigma_x: float = SIGMA_X, sigma_y: float = SIGMA_Y, n_stds: float = N_STDS,
                  size: int = KERNEL_SIZE, dtype: torch.dtype = torch.float32,
                  device: torch.device | str | None = None) -> Tensor:
    """The real Gabor filter bank, (K, 1, size, size).

    Kernel k is the real part of ``skimage.filters.gabor_kernel(frequency, theta=π − kπ/K,
    sigma_x=sigma_x, sigma_y=sigma_y, n_stds=n_stds)`` (computed in float64 with the same
    formula, on the same (2y0+1)×(2x0+1) support) zero-padded, centred, to size × size. Row =
    y offset, column = x offset. Bin k responds most to stripes along (sin θ_k, cos θ_k).
    Raises InputError if a kernel's support does not fit in ``size``.
    """
    k = _kernels_f64(n_orientations, float(frequency), float(sigma_x), float(sigma_y),
                     float(n_stds), int(size))
    return k.to(dtype=dtype, device=device)


def angular_distance(a: Tensor, b: Tensor) -> Tensor:
    """π-ambiguous angle between line angles (radians, any range): |((a − b + π/2) mod π) − π/2|.

    Broadcasts; result in [0, π/2].
    """
    return torch.abs(torch.remainder(a - b + math.pi / 2, math.pi) - math.pi / 2)


def _bin_distance_sq(n: int, dtype: torch.dtype, device) -> Tensor:
    """D[a, b] = d(θ_a, θ_b)², (K, K), exact in bins: min(|a − b|, K − |a − b|)·π/K."""
    i = torch.arange(n, device=device)
    j = (i.view(-1, 1) - i.view(1, -1)).abs()
    j = torch.minimum(j, n - j)
    return (j.to(torch.float64) * (math.pi / n)).square().to(dtype)


def flat_variance(n_orientations: int = N_ORIENTATIONS) -> float:
    """V of a flat response (all F_k equal): (1/K) Σ_k d(0, θ_k)², ≈ π²/12 for large K."""
    j = np.arange(n_orientations)
    d = np.minimum(j, n_orientations - j) * (math.pi / n_orientations)
    return float(np.mean(d**2))


def confidence_from_variance(variance: Tensor, n_orientations: int = N_ORIENTATIONS) -> Tensor:
    """c = clamp(1 − V / V_flat, 0, 1); the project's one Gabor confidence (any shape)."""
    return (1.0 - variance / flat_variance(n_orientations)).clamp(0.0, 1.0)


# --------------------------------------------------------------------------------------------
# Grey conversion and difference of Gaussians


def _float_dtype(t: Tensor) -> torch.dtype:
    return torch.float64 if t.dtype == torch.float64 else torch.float32


def to_grey(image: Tensor) -> Tensor:
    """Grey (N, 1, H, W) from RGB (N, 3, H, W) (0.2989 R + 0.5870 G + 0.1140 B) or (N, 1, H, W).

    Any affine intensity range works (uint8 0–255, [0, 1], [−1, 1]): the DoG that follows is
    linear and removes constants, so a·I + b yields the same orientations and confidences.
    Integer inputs become float32; float64 stays float64, other floats become float32.
    """
    require(isinstance(image, Tensor) and image.ndim == 4 and image.shape[1] in (1, 3),
            f"image must be (N, 3, H, W) or (N, 1, H, W), got {tuple(getattr(image, 'shape', ()))}")
    x = image.to(_float_dtype(image))
    if x.shape[1] == 1:
        return x
    w = torch.tensor(GREY_WEIGHTS, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    return (x * w).sum(dim=1, keepdim=True)


def gaussian_kernel1d(sigma: float, truncate: float = DOG_TRUNCATE, dtype=torch.float64,
                      device=None) -> Tensor:
    """SciPy's normalised 1-D Gaussian, radius int(truncate·σ + 0.5): (2r + 1,)."""
    require(sigma >= 0, f"sigma must be >= 0, got {sigma}")
    r = int(truncate * sigma + 0.5)
    if r == 0 or sigma == 0:
        return torch.ones(1, dtype=dtype, device=device)
    x = torch.arange(-r, r + 1, dtype=torch.float64)
    w = torch.exp(-0.5 / (sigma * sigma) * x * x)
    return (w / w.sum()).to(dtype=dtype, device=device)


def gaussian_blur(image: Tensor, sigma: float, truncate: float = DOG_TRUNCATE) -> Tensor:
    """scipy.ndimage.gaussian_filter(mode='nearest', truncate) of each (N, 1, H, W) image.

    Separable: one row pass and one column pass, replicate padding of radius int(truncate·σ+0.5).
    """
    w = gaussian_kernel1d(sigma, truncate, image.dtype, image.device)
    r = w.numel() // 2
    if r == 0:
        return image.clone()
    n, c, h, wd = image.shape
    x = image.reshape(n * c, 1, h, wd)
    x = F.conv2d(F.pad(x, (r, r, 0, 0), mode="replicate"), w.view(1, 1, 1, -1))
    x = F.conv2d(F.pad(x, (0, 0, r, r), mode="replicate"), w.view(1, 1, -1, 1))
    return x.reshape(n, c, h, wd)


def difference_of_gaussians(grey: Tensor, sigma_low: float = DOG_SIGMA_LOW,
                            sigma_high: float = DOG_SIGMA_HIGH,
                            truncate: float = DOG_TRUNCATE) -> Tensor:
    """G_low ∗ grey − G_high ∗ grey for grey (N, 1, H, W) → (N, 1, H, W).

    Equals ``skimage.filters.difference_of_gaussians(img, sigma_low, sigma_high)`` on a float
    image (mode 'nearest', truncate 4.0), i.e. SciPy's ``gaussian_filter`` difference.
    """
    require(isinstance(grey, Tensor) and grey.ndim == 4 and grey.shape[1] == 1,
            f"grey must be (N, 1, H, W), got {tuple(getattr(grey, 'shape', ()))}")
    require(0 <= sigma_low <= sigma_high,
            f"need 0 <= sigma_low <= sigma_high, got {sigma_low}, {sigma_high}")
    grey = grey.to(_float_dtype(grey))
    return gaussian_blur(grey, sigma_low, truncate) - gaussian_blur(grey, sigma_high, truncate)


# --------------------------------------------------------------------------------------------
# Responses, band by band


@lru_cache(maxsize=8)
def _cached_kernels(n, f, sx, sy, ns, size, dtype, device) -> Tensor:
    return gabor_kernels(n, f, sx, sy, ns, size, dtype=dtype, device=device)


@lru_cache(maxsize=4)
def _kernel_spectra(kernel_key: tuple, rows: int, cols: int, dtype, device) -> Tensor:
    """Real spectra (K, rows, cols//2 + 1) of the kernels placed centred at (0, 0) on a periodic
    rows × cols grid (taps that wrap more than once add up, as periodic convolution requires).
    Point-symmetric kernels have real spectra, so only the real part is kept."""
    k = _cached_kernels(*kernel_key, torch.float64, torch.device("cpu"))[:, 0]
    n, size, _ = k.shape
    r = size // 2
    off = torch.arange(-r, r + 1)
    grid = torch.zeros(n, rows, cols, dtype=torch.float64)
    yy = (off % rows).view(-1, 1).expand(size, size).reshape(-1)
    xx = (off % cols).view(1, -1).expand(size, size).reshape(-1)
    flat = grid.view(n, rows * cols)
    flat.index_add_(1, yy * cols + xx, k.reshape(n, -1))
    return torch.fft.rfft2(grid).real.to(dtype=dtype, device=device)


def _responses_direct(band: Tensor, kernels_cl: Tensor) -> Tensor:
    """band (n, 1, b + 2r, W + 2r), periodically padded → signed responses (n, b, W, K).

    channels_last conv (on CPU, oneDNN runs it up to 3x faster than NCHW on small images),
    whose output is pixel-major, so the per-pixel reductions over K read contiguous memory."""
    out = F.conv2d(band.contiguous(memory_format=torch.channels_last), kernels_cl)
    return out.permute(0, 2, 3, 1)


def _reduce(resp: Tensor, dist_sq: Tensor, v_flat: float, floor: Tensor):
    """Signed responses (n, b, W, K) → k* (int64), V (n, b, W) and F = |responses| (in place)."""
    f = resp.abs_()
    total = f.sum(dim=-1)
    kstar = f.max(dim=-1).indices  # first maximum; faster than argmax on CPU
    num = torch.linalg.vecdot(f, dist_sq[kstar])
    empty = total <= floor.view(-1, 1, 1)
    var = torch.where(empty, torch.full_like(total, v_flat), num / torch.where(empty, 1.0, total))
    kstar = torch.where(empty, 0, kstar)
    return kstar, var, f


def _wrap(idx: Tensor, n: int) -> Tensor:
    return torch.remainder(idx, n)


@torch.no_grad()
def orientation_map(image: Tensor, *, n_orientations: int = N_ORIENTATIONS,
                    frequency: float = FREQUENCY, sigma_x: float = SIGMA_X,
                    sigma_y: float = SIGMA_Y, n_stds: float = N_STDS,
                    sigma_low: float = DOG_SIGMA_LOW, sigma_high: float = DOG_SIGMA_HIGH,
                    method: str = DEFAULT_METHOD, return_responses: bool = False,
                    max_chunk_bytes: int | None = None) -> GaborResult:
    """Gabor orientation map of a batch (the module doc's recipe).

    image: (N, 3, H, W) RGB or (N, 1, H, W) grey, any affine intensity range, any device.
    method: "direct" (conv2d) or "fft"; both give the same result up to float rounding.
    return_responses: also return F (N, K, H, W) (memory N·K·H·W floats; off by default).
    max_chunk_bytes: working memory of one band of rows (at least one row of one image is
        processed at a time); None: :data:`DEFAULT_CHUNK_BYTES` for the image's device type.
    Returns a :class:`GaborResult` with theta, index, variance, confidence (N, H, W) on the
    image's device, float64 for float64 input, float32 otherwise. Not differentiable (runs
    under ``torch.no_grad``): it is a supervision target.
    """
    require(method in ("direct", "fft"), f"method must be 'direct' or 'fft', got {method!r}")
    grey = to_grey(image)
    n, _, h, w = grey.shape
    require(h >= 1 and w >= 1 and n >= 1, f"empty image batch {tuple(image.shape)}")
    dtype, device = grey.dtype, grey.device
    # Remove each image's mean (exactly, in float64): the DoG ignores constants anyway.
    mean = grey.to(torch.float64).mean(dim=(1, 2, 3), keepdim=True)
    grey = (grey.to(torch.float64) - mean).to(dtype)
    floor = _NO_SIGNAL_FLOOR * grey.abs().amax(dim=(1, 2, 3))
    dog = difference_of_gaussians(grey, sigma_low, sigma_high)

    key = (int(n_orientations), float(frequency), float(sigma_x), float(sigma_y), float(n_stds),
           KERNEL_SIZE)
    kernels = _cached_kernels(*key, dtype, device).contiguous(memory_format=torch.channels_last)
    nk, r = kernels.shape[0], KERNEL_SIZE // 2
    dist_sq = _bin_distance_sq(nk, dtype, device)
    v_flat = flat_variance(nk)

    # Band geometry from the memory budget.
    if max_chunk_bytes is None:
        max_chunk_bytes = DEFAULT_CHUNK_BYTES.get(device.type, _OTHER_DEVICE_CHUNK_BYTES)
    row_bytes = nk * w * grey.element_size() * _TEMPS_PER_RESPONSE
    rows_fit = max(1, int(max_chunk_bytes) // row_bytes)
    if method == "fft":  # the y halo costs 2r FFT rows per band: keep bands >= 6r rows
        rows_fit = max(rows_fit, 3 * 2 * r)
    if rows_fit >= h:  # whole images per chunk
        imgs_per_chunk, band = max(1, rows_fit // h), h
    else:
        imgs_per_chunk, band = 1, rows_fit
    whole = band == h

    index = torch.empty(n, h, w, dtype=torch.int64, device=device)
    variance = torch.empty(n, h, w, dtype=dtype, device=device)
    responses = (torch.empty(n, nk, h, w, dtype=dtype, device=device)
                 if return_responses else None)

    cols = _wrap(torch.arange(-r, w + r, device=device), w)
    if method == "fft":
        rows_fft = h if whole else band + 2 * r
        spectra = _kernel_spectra(key, rows_fft, w, dtype, device)

    for i0 in range(0, n, imgs_per_chunk):
        i1 = min(n, i0 + imgs_per_chunk)
        d = dog[i0:i1]
        for p0 in range(0, h, band):
            b = min(band, h - p0)
            if method == "direct":
                rows = _wrap(torch.arange(p0 - r, p0 + b + r, device=device), h)
                x = d.index_select(2, rows).index_select(3, cols)
                resp = _responses_direct(x, kernels)
            elif whole:
                resp = torch.fft.irfft2(torch.fft.rfft2(d) * spectra, s=(h, w))
                resp = resp.permute(0, 2, 3, 1)
            else:
                rows = _wrap(torch.arange(p0 - r, p0 - r + rows_fft, device=device), h)
                spec = torch.fft.rfft2(d.index_select(2, rows)) * spectra
                resp = torch.fft.irfft2(spec, s=(rows_fft, w))[:, :, r:r + b].permute(0, 2, 3, 1)
            kstar, var, f = _reduce(resp, dist_sq, v_flat, floor[i0:i1])
            index[i0:i1, p0:p0 + b] = kstar
            variance[i0:i1, p0:p0 + b] = var
            if responses is not None:
                responses[i0:i1, :, p0:p0 + b] = f.permute(0, 3, 1, 2)
    theta = index.to(dtype) * (math.pi / nk)
    return GaborResult(theta=theta, index=index, variance=variance,
                       confidence=confidence_from_variance(variance, nk), responses=responses)


# --------------------------------------------------------------------------------------------
# NumPy / OpenCV reference


def orientation_map_reference(image: np.ndarray, *, n_orientations: int = N_ORIENTATIONS,
                              frequency: float = FREQUENCY, sigma_x: float = SIGMA_X,
                              sigma_y: float = SIGMA_Y, n_stds: float = N_STDS,
                              sigma_low: float = DOG_SIGMA_LOW,
                              sigma_high: float = DOG_SIGMA_HIGH,
                              return_responses: bool = False,
                              dtype: type = np.float64) -> GaborResult:
    """The same map in NumPy/OpenCV (float64 by default), for tests and benchmarks.

    image: (H, W) grey or (H, W, 3) RGB array. Uses scikit-image's ``difference_of_gaussians``
    and ``gabor_kernel`` (real part, θ′ = π − θ_k) and one ``cv2.filter2D`` per kernel
    (filter2D correlates; the real Gabor kernel is point-symmetric, so that is the convolution)
    on the DoG padded once by 8 pixels with ``cv2.copyMakeBorder(BORDER_WRAP)``, then cropped.
    Not ``filter2D(..., borderType=BORDER_WRAP)`` directly: in OpenCV 5.1.0 that gives wrong
    values along the image border (errors ~0.3 on unit noise) as soon as a side is >= 250 px.
    ``dtype`` is that of the filtering and reductions (float64 for tests; float32 gives the fair
    OpenCV baseline of the benchmark). Returns a :class:`GaborResult` of NumPy arrays (H, W).
    """
    import cv2
    from skimage.filters import difference_of_gaussians as sk_dog
    from skimage.filters import gabor_kernel

    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 3 and img.shape[2] == 3:
        grey = img @ np.asarray(GREY_WEIGHTS)
    elif img.ndim == 2:
        grey = img
    else:
        raise InputError(f"image must be (H, W) or (H, W, 3), got {img.shape}")
    dtype = np.dtype(dtype)
    require(dtype in (np.float32, np.float64), f"dtype must be float32 or float64, got {dtype}")
    depth = cv2.CV_64F if dtype == np.float64 else cv2.CV_32F
    dog = sk_dog(grey, sigma_low, sigma_high).astype(dtype)
    h, w = grey.shape
    r = KERNEL_SIZE // 2
    reps = (r // h + 1, r // w + 1)  # copyMakeBorder wraps once: tile first for tiny images
    big = np.tile(dog, reps) if reps != (1, 1) else dog
    padded = cv2.copyMakeBorder(big, r, r, r, r, cv2.BORDER_WRAP)
    resp = np.empty((n_orientations,) + grey.shape, dtype=dtype)
    for k in range(n_orientations):
        g = gabor_kernel(frequency, theta=math.pi - k * math.pi / n_orientations,
                         sigma_x=sigma_x, sigma_y=sigma_y, n_stds=n_stds).real.astype(dtype)
        require(max(g.shape) <= KERNEL_SIZE, f"Gabor kernel {g.shape} exceeds {KERNEL_SIZE}")
        resp[k] = np.abs(cv2.filter2D(padded, depth, g)[r:r + h, r:r + w])
    kstar = resp.argmax(axis=0)
    j = np.abs(np.arange(n_orientations)[:, None] - np.arange(n_orientations)[None, :])
    table = ((np.minimum(j, n_orientations - j) * (math.pi / n_orientations)) ** 2).astype(dtype)
    total = resp.sum(axis=0)
    v_flat = flat_variance(n_orientations)
    empty = total <= _NO_SIGNAL_FLOOR * np.abs(grey - grey.mean()).max()
    num = (np.moveaxis(table[kstar], -1, 0) * resp).sum(axis=0)  # Σ_k d(θ*, θ_k)² F_k
    var = np.where(empty, v_flat, num / np.where(empty, 1.0, total))
    kstar = np.where(empty, 0, kstar)
    conf = np.clip(1.0 - var / v_flat, 0.0, 1.0)
    return GaborResult(theta=kstar * (math.pi / n_orientations), index=kstar, variance=var,
                       confidence=conf, responses=resp if return_responses else None)
