"""Volume rendering, paper Eq. 3, with PanoHead's sampling scheme (reference/panohead.md §8).

    C = Σ_i T_i α_i c_i,   T_i = Π_{j<i} (1 − α_j),   α_i = 1 − exp(−σ_i δ_i).

Quadrature (one convention for teacher and student). Following PanoHead's ray marcher, a ray with
S sorted samples t_0 < … < t_{S−1} is split into the S − 1 intervals between consecutive samples.
The field is evaluated once at the samples; the raw density, the values and t are averaged onto
the interval midpoints, δ_i = t_{i+1} − t_i, and the density activation (PanoHead: softplus(x − 1);
the student: SDF → density, :mod:`panohair.render.sdf2dens`) is applied to the *averaged raw*
quantity. For an SDF that average is (to second order) the SDF at the interval midpoint, so σ_i,
c_i and t_i all describe the same point, no extra evaluations are needed, coarse evaluations are
reused by the fine pass, and no artificial "last δ" is needed. Using the same quadrature as the
teacher keeps distilled images and densities comparable.

Transmittance is computed as T_i = exp(−Σ_{j<i} σ_j δ_j), which equals Π_{j<i}(1 − α_j) exactly
(PanoHead adds 1e-10 to each factor; negligible) and has stable gradients when α_j → 1.

Empty rays: depth = Σ w_i t_i / Σ w_i where the accumulated opacity Σ w_i exceeds ``eps``; rays
with no opacity get ``empty_depth`` (default: the ray's last midpoint depth, i.e. the far end — what
PanoHead's NaN → +∞ → clamp to the batch's max depth gives when all rays share ``far``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Union

import torch
from torch import Tensor

__all__ = [
    "RenderOutput",
    "composite",
    "importance_depths",
    "intervals",
    "march",
    "render_rays",
    "sample_pdf",
    "stratified_depths",
]

Values = Union[Tensor, Mapping[str, Tensor]]
Field = Callable[[Tensor], tuple[Tensor, Values]]


def _uniform(shape: tuple[int, ...], generator: torch.Generator, device, dtype) -> Tensor:
    """U(0, 1) draws from ``generator`` (on its own device), moved to ``device``."""
    return torch.rand(shape, generator=generator, device=generator.device).to(device=device, dtype=dtype)


# --------------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------------

def stratified_depths(
    near: Tensor | float,
    far: Tensor | float,
    n: int,
    shape: tuple[int, ...],
    generator: torch.Generator | None = None,
    device=None,
    dtype: torch.dtype = torch.float32,
) -> Tensor:
    """PanoHead's coarse depths: t_k = near + (k + u_k)·Δ, Δ = (far − near)/(n − 1), k < n.

    near, far: floats or tensors broadcastable to ``shape`` (the ray batch shape, e.g. (B, R)).
    u_k ~ U(0, 1) independently per ray and sample from ``generator``; with ``generator=None``
    u_k = ½ (deterministic interval midpoints). As in PanoHead the last sample may lie beyond
    ``far`` (up to far + Δ). Returns t (*shape, n), sorted along the last axis.
    """
    if n < 2:
        raise ValueError(f"need at least 2 coarse samples, got {n}")
    near = torch.as_tensor(near, dtype=dtype, device=device).expand(shape)
    far = torch.as_tensor(far, dtype=dtype, device=device).expand(shape)
    delta = (far - near) / (n - 1)
    k = torch.arange(n, dtype=dtype, device=device)
    if generator is None:
        u = torch.full((*shape, n), 0.5, dtype=dtype, device=device)
    else:
        u = _uniform((*shape, n), generator, device, dtype)
    return near[..., None] + (k + u) * delta[..., None]


def sample_pdf(
    bins: Tensor,
    weights: Tensor,
    n: int,
    generator: torch.Generator | None = None,
    u: Tensor | None = None,
) -> Tensor:
    """Inverse-CDF sampling of a piecewise-constant pdf.

    bins: (..., K + 1) sorted bin edges; weights: (..., K) non-negative bin weights (1e-5 is added,
    then normalised). u ~ U(0, 1) from ``generator`` (not stratified, as PanoHead), or the given
    ``u`` (..., n), or the deterministic u = (k + ½)/n when both are None. Within a bin the depth is
    linear in u; a bin whose CDF step is below 1e-5 uses 1 as the denominator (PanoHead).
    Returns (..., n), in the order of u (unsorted), without gradient.
    """
    if bins.shape[-1] != weights.shape[-1] + 1:
        raise ValueError(f"bins (..., K+1) and weights (..., K) disagree: {tuple(bins.shape)}, {tuple(weights.shape)}")
    with torch.no_grad():
        batch = weights.shape[:-1]
        k = weights.shape[-1]
        w = weights.detach().reshape(-1, k) + 1e-5
        b = bins.detach().reshape(-1, k + 1)
        pdf = w / w.sum(-1, keepdim=True)
        cdf = torch.cat([torch.zeros_like(pdf[:, :1]), torch.cumsum(pdf, -1)], dim=-1)
        cdf[:, -1] = 1.0
        if u is not None:
            u = u.to(w).reshape(-1, n)
        elif generator is None:
            u = ((torch.arange(n, dtype=w.dtype, device=w.device) + 0.5) / n).expand(w.shape[0], n)
        else:
            u = _uniform((w.shape[0], n), generator, w.device, w.dtype)
        u = u.contiguous()
        idx = (torch.searchsorted(cdf.contiguous(), u, right=True) - 1).clamp(0, k - 1)
        lo, hi = cdf.gather(-1, idx), cdf.gather(-1, idx + 1)
        step = hi - lo
        step = torch.where(step < 1e-5, torch.ones_like(step), step)
        frac = ((u - lo) / step).clamp(0.0, 1.0)
        b_lo, b_hi = b.gather(-1, idx), b.gather(-1, idx + 1)
        return (b_lo + frac * (b_hi - b_lo)).reshape(*batch, n)


def importance_depths(
    t_coarse: Tensor,
    weights: Tensor,
    n: int,
    generator: torch.Generator | None = None,
    u: Tensor | None = None,
) -> Tensor:
    """PanoHead's importance samples from a coarse pass.

    t_coarse: (..., S) sorted coarse depths (S ≥ 4); weights: (..., S − 1) coarse interval weights
    (from :func:`march`). The weights are max-pooled (kernel 2, stride 1, padding 1), avg-pooled
    (kernel 2, stride 1), raised by 0.01, and entries 1 … S − 3 are taken as the pdf over the
    intervals between consecutive coarse midpoints (the last midpoint unused); see
    :func:`sample_pdf` (which also explains ``generator`` and ``u``). Returns (..., n) fine depths,
    unsorted and detached.
    """
    s = t_coarse.shape[-1]
    if s < 4:
        raise ValueError(f"importance sampling needs at least 4 coarse samples, got {s}")
    if weights.shape[-1] != s - 1:
        raise ValueError(f"weights must have S - 1 = {s - 1} entries, got {weights.shape[-1]}")
    with torch.no_grad():
        w = weights.detach()
        pooled = torch.maximum(torch.cat([w[..., :1], w], -1), torch.cat([w, w[..., -1:]], -1))  # (.., S)
        smooth = 0.5 * (pooled[..., :-1] + pooled[..., 1:]) + 0.01  # (.., S − 1)
        mids = 0.5 * (t_coarse[..., 1:] + t_coarse[..., :-1]).detach()  # (.., S − 1)
        return sample_pdf(mids[..., :-1], smooth[..., 1:-1], n, generator, u)


# --------------------------------------------------------------------------------------------
# Compositing
# --------------------------------------------------------------------------------------------

def intervals(t: Tensor) -> tuple[Tensor, Tensor]:
    """Interval midpoints and lengths of sorted samples t (..., S): both (..., S − 1)."""
    return 0.5 * (t[..., 1:] + t[..., :-1]), t[..., 1:] - t[..., :-1]


def composite(
    density: Tensor,
    t: Tensor,
    deltas: Tensor,
    values: Tensor | None = None,
    empty_depth: float | None = None,
    eps: float = 1e-10,
) -> dict[str, Tensor]:
    """Paper Eq. 3 over K quadrature intervals.

    density σ: (..., K) ≥ 0; t: (..., K) depth of each interval (its midpoint); deltas δ: (..., K)
    interval lengths; values: optional (..., K, C). Returns a dict with
      ``weights`` w_i = T_i α_i (..., K), ``opacity`` Σ w_i (...), ``depth`` Σ w_i t_i / Σ w_i (...)
      (``empty_depth``, default t[..., −1], where the opacity is ≤ ``eps``), and ``values``
      Σ w_i c_i (..., C) when values are given (no background is added).
    """
    od = density * deltas
    alpha = -torch.expm1(-od)
    # Exclusive cumulative sum built from the shifted sum (not cumsum − od, which loses T_i in
    # float32 when one σδ is huge).
    before = torch.cat([torch.zeros_like(od[..., :1]), torch.cumsum(od[..., :-1], -1)], -1)
    weights = torch.exp(-before) * alpha
    opacity = weights.sum(-1)
    if empty_depth is None:
        fill = t[..., -1]
    else:
        fill = torch.full_like(opacity, float(empty_depth))
    filled = opacity > eps
    depth = torch.where(filled, (weights * t).sum(-1) / opacity.clamp_min(eps), fill)
    out = {"weights": weights, "opacity": opacity, "depth": depth}
    if values is not None:
        out["values"] = (weights[..., None] * values).sum(-2)
    return out


def march(
    raw: Tensor,
    t: Tensor,
    values: Tensor | None = None,
    activation: Callable[[Tensor], Tensor] | None = None,
    empty_depth: float | None = None,
) -> dict[str, Tensor]:
    """PanoHead's ray marcher over S sorted samples (S − 1 intervals; see the module docstring).

    raw: (..., S) the field's raw density at the samples (an SDF when ``activation`` is an
    SDF → density map; the density itself when ``activation`` is None); t: (..., S) sorted depths;
    values: optional (..., S, C). raw, values and t are averaged onto interval midpoints, then
    σ = activation(raw_mid). Returns :func:`composite`'s dict plus ``t`` (the midpoints, (..., S − 1))
    and ``density`` (..., S − 1).
    """
    t_mid, deltas = intervals(t)
    raw_mid = 0.5 * (raw[..., 1:] + raw[..., :-1])
    density = raw_mid if activation is None else activation(raw_mid)
    v_mid = None if values is None else 0.5 * (values[..., 1:, :] + values[..., :-1, :])
    out = composite(density, t_mid, deltas, v_mid, empty_depth)
    out["t"] = t_mid
    out["density"] = density
    return out


# --------------------------------------------------------------------------------------------
# High level
# --------------------------------------------------------------------------------------------

@dataclass
class RenderOutput:
    """Result of :func:`render_rays` for rays (B, R).

    values: (B, R, C) composited values, or a dict of (B, R, C_k) when the field returned a dict.
    depth, opacity: (B, R). weights, t, density: (B, R, S − 1) per interval (t = midpoints).
    t_samples, raw: (B, R, S) the sorted samples and the field's raw output there (the SDF, for an
    SDF field: ready for :func:`panohair.render.surface.first_sign_change`). S = n_coarse + n_fine.
    """

    values: Values | None
    depth: Tensor
    opacity: Tensor
    weights: Tensor
    t: Tensor
    density: Tensor
    t_samples: Tensor
    raw: Tensor


def _flatten_values(values: Values | None) -> tuple[Tensor | None, list[tuple[str, int]] | None]:
    if values is None or isinstance(values, Tensor):
        return values, None
    keys = [(k, v.shape[-1]) for k, v in values.items()]
    return torch.cat([values[k] for k, _ in keys], -1), keys


def _unflatten_values(x: Tensor | None, keys) -> Values | None:
    if keys is None or x is None:
        return x
    parts = torch.split(x, [c for _, c in keys], dim=-1)
    return {k: p for (k, _), p in zip(keys, parts)}


def _eval_field(field: Field, o: Tensor, d: Tensor, t: Tensor):
    """Evaluate ``field`` at depths t (B, r, S): raw (B, r, S), values (B, r, S, C) or None."""
    b, r, s = t.shape
    pts = (o[:, :, None, :] + t[..., None] * d[:, :, None, :]).reshape(b, r * s, 3)
    raw, values = field(pts)
    if raw.shape != (b, r * s):
        raise ValueError(f"field returned density of shape {tuple(raw.shape)}, expected {(b, r * s)}")
    flat, keys = _flatten_values(values)
    if flat is not None:
        flat = flat.reshape(b, r, s, flat.shape[-1])
    return raw.reshape(b, r, s), flat, keys


def render_rays(
    field: Field,
    origins: Tensor,
    dirs: Tensor,
    near: Tensor | float = 2.25,
    far: Tensor | float = 3.3,
    n_coarse: int = 48,
    n_fine: int = 48,
    generator: torch.Generator | None = None,
    activation: Callable[[Tensor], Tensor] | None = None,
    chunk: int | None = None,
    empty_depth: float | None = None,
) -> RenderOutput:
    """Render rays with PanoHead's coarse + importance scheme and ray marcher.

    field: points (B, M, 3) → (raw (B, M), values (B, M, C) or {name: (B, M, C_k)} or None); raw
    is the density, or what ``activation`` turns into density at interval midpoints (e.g. an SDF
    with ``activation=SDF2Dens(...)``; PanoHead: ``lambda x: softplus(x - 1)``). For SDF fields
    prefer returning the SDF with the activation over returning the density: averaging the SDF is
    the midpoint rule, and on a sphere it halves the mean depth error of averaging densities.
    origins, dirs: (B, R, 3), unit dirs; B indexes the field's batch (one latent each).
    near, far: floats or tensors broadcastable to (B, R). n_coarse stratified samples
    (:func:`stratified_depths`), then n_fine importance samples (:func:`importance_depths`) drawn
    from the detached coarse weights; the field is evaluated at the fine depths only and the two
    sets are merged and sorted. generator: randomness for both steps (None: deterministic
    midpoints and u = (k + ½)/n). All random numbers are drawn for all rays up front, so ``chunk``
    (rays per field call, per batch element; None: all) changes memory use, not the result.
    Returns :class:`RenderOutput`.
    """
    if origins.shape != dirs.shape or origins.ndim != 3 or origins.shape[-1] != 3:
        raise ValueError(f"origins and dirs must both be (B, R, 3), got {tuple(origins.shape)}, {tuple(dirs.shape)}")
    b, r, _ = origins.shape
    dev, dt = origins.device, origins.dtype
    t_coarse = stratified_depths(near, far, n_coarse, (b, r), generator, dev, dt)
    u_fine = None
    if n_fine > 0 and generator is not None:
        u_fine = _uniform((b, r, n_fine), generator, dev, dt)
    chunk = r if chunk is None else max(1, int(chunk))

    pieces = []
    keys = None
    for start in range(0, r, chunk):
        sl = slice(start, min(start + chunk, r))
        o, d, tc = origins[:, sl], dirs[:, sl], t_coarse[:, sl]
        raw, vals, keys = _eval_field(field, o, d, tc)
        t_all = tc
        if n_fine > 0:
            with torch.no_grad():
                coarse = march(raw, tc, None, activation)
            u = None if u_fine is None else u_fine[:, sl]
            tf = importance_depths(tc, coarse["weights"], n_fine, None, u)
            raw_f, vals_f, _ = _eval_field(field, o, d, tf)
            t_all, order = torch.sort(torch.cat([tc, tf], -1), dim=-1)
            raw = torch.cat([raw, raw_f], -1).gather(-1, order)
            if vals is not None:
                vals = torch.cat([vals, vals_f], -2)
                vals = vals.gather(-2, order[..., None].expand(-1, -1, -1, vals.shape[-1]))
        out = march(raw, t_all, vals, activation, empty_depth)
        out["t_samples"], out["raw"] = t_all, raw
        pieces.append(out)

    cat = {k: torch.cat([p[k] for p in pieces], dim=1) for k in pieces[0]}
    return RenderOutput(
        values=_unflatten_values(cat.get("values"), keys),
        depth=cat["depth"],
        opacity=cat["opacity"],
        weights=cat["weights"],
        t=cat["t"],
        density=cat["density"],
        t_samples=cat["t_samples"],
        raw=cat["raw"],
    )

