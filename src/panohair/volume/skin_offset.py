"""Enlarging the head model locally where the visible skin shows it too small (the ears, mostly).

The fit of :mod:`panohair.volume.head_fit` stretches one template along three axes, so a part that
varies on its own — an ear larger than the template's, a fuller cheek — stays too small: the
visible skin there lies outside the model, and the hair volume (the hair's extrusion minus the
model) keeps the space of the true head's hidden part. Strands grown there pass through the ear
(synthetic teacher: the strands entering the true head by > 3 mm on seeds 1001 and 2001 lie behind
the ears, at the ears' height, on the model's surface; both seeds have ears 9 % and 20 % larger
than the template's).

So the model's SDF is lowered by an offset field δ ≥ 0, s'(x) = s(x) − δ(x), with

    δ(x) = max_i  min(r_i, cap) · exp(−|x − p_i|² / 2σ²)       r_i = s(p_i) > 0

over the skin points p_i (the fit's, on the teacher's surface by default) that lie outside the
model: near a visible point the model reaches it, and the offset carries on under the hair for
about σ, as far as a hidden part of the same ear goes. A maximum rather than a weighted mean,
because where the model is right next to where it is too small (the rim of an ear) the mean would
split the difference. Nothing is ever shrunk (:mod:`panohair.volume.under_hair` does that, from the
hair's side). δ lives on a lattice of σ/2 over the outside points' box and is read trilinearly;
the mesh's vertices move out along the SDF's normal by δ there, so roots sit on the new surface.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from panohair.volume.scalp import ScalpModel

__all__ = ["SKIN_CAP", "SKIN_SIGMA", "expand_to_skin", "skin_offset_field"]

SKIN_SIGMA = 0.01
"""How far (world units: 1 cm) the offset of one skin point reaches, as a Gaussian's σ."""
SKIN_CAP = 0.006
"""The largest offset (6 mm): a skin point farther outside the model is a label error or a
feature (a nose, an ear's rim) the model has no business following further."""
NEIGHBOURS = 8
"""Skin points read per lattice node (the nearest ones within 3σ)."""


def skin_offset_field(model: ScalpModel, skin_points: np.ndarray, sigma: float = SKIN_SIGMA,
                      cap: float = SKIN_CAP):
    """δ as a function of points (M, 3) → (M,) float32 ≥ 0 (module docstring), from skin points
    (S, 3); None when no skin point lies outside the model."""
    p = np.asarray(skin_points, np.float64).reshape(-1, 3)
    r = model.head_sdf(p.astype(np.float32)).astype(np.float64) if len(p) else np.zeros(0)
    outside = r > 0
    if not outside.any():
        return None
    p, r = p[outside], np.minimum(r[outside], cap)
    h = sigma / 2.0
    lo = p.min(0) - 3 * sigma
    dims = np.ceil((p.max(0) + 3 * sigma - lo) / h).astype(int) + 1
    # only the nodes within 3σ of a point are read (a distance transform of the points' voxels)
    occupied = np.ones(dims, bool)
    occupied[tuple(np.rint((p - lo) / h).astype(int).T)] = False
    near = ndimage.distance_transform_edt(occupied) * h <= 3 * sigma + h
    nodes = lo + h * np.argwhere(near)
    k = min(NEIGHBOURS, len(p))
    dist, idx = cKDTree(p).query(nodes, k=k, distance_upper_bound=3 * sigma, workers=-1)
    dist, idx = dist.reshape(len(nodes), k), idx.reshape(len(nodes), k)
    found = np.isfinite(dist)
    weight = np.exp(-0.5 * (np.where(found, dist, 0.0) / sigma) ** 2)
    lattice = np.zeros(dims)
    lattice[near] = np.where(found, weight * r[np.minimum(idx, len(r) - 1)], 0.0).max(1)

    def delta(points: np.ndarray) -> np.ndarray:
        q = (np.asarray(points, np.float64).reshape(-1, 3) - lo) / h
        return ndimage.map_coordinates(lattice, q.T, order=1, mode="constant", cval=0.0).astype(np.float32)

    return delta


def expand_to_skin(model: ScalpModel, skin_points: np.ndarray, sigma: float = SKIN_SIGMA,
                   cap: float = SKIN_CAP) -> ScalpModel:
    """The model with s' = s − δ and its vertices moved out by δ along ∇s (module docstring);
    ``model`` itself when no skin point lies outside it. :attr:`ScalpModel.skin_offset` records
    the largest move of a vertex."""
    delta = skin_offset_field(model, skin_points, sigma, cap)
    if delta is None:
        return model
    inner = model.head_sdf
    v = model.vertices.astype(np.float32)
    move = delta(v)
    e = 1e-3
    grad = np.stack([inner(v + e * d) - inner(v - e * d) for d in np.eye(3, dtype=np.float32)], 1)
    normal = grad / np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-12)

    def sdf(points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, np.float32)
        return (inner(pts) - delta(pts)).astype(np.float32)

    return replace(model, vertices=(v + move[:, None] * normal).astype(np.float32), head_sdf=sdf,
                   skin_offset=float(move.max()) if len(move) else 0.0)
