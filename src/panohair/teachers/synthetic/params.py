"""Latent codes → style parameters of the synthetic head-and-hair teacher.

The map is smooth, deterministic and differentiable:

* ``z`` (N, 512) is drawn per seed from ``torch.Generator().manual_seed(seed)``.
* ``u = z Mᵀ`` with a fixed (P, 512) matrix ``M`` whose rows are orthonormal (the Q factor of a
  QR decomposition of a Gaussian matrix drawn from :data:`PROJECTION_SEED`, with the signs fixed so
  that diag(R) > 0). When z ~ N(0, I₅₁₂) this gives u ~ N(0, I_P) exactly, so the quantiles
  ``q = Φ(u)`` (Φ = standard normal CDF) are independent and uniform on (0, 1).
* every parameter is ``lo + (hi − lo)·q``: a parameter is uniform on its range over random seeds,
  smooth in z, and interpolating z morphs every parameter continuously.

There are no discrete choices anywhere: hairstyle *families* are only labels computed from the
continuous parameters (:func:`family_of`), never inputs of the fields.

World units are PanoHead's (y up, the face looks toward +z, head inside [−0.5, 0.5]³).
"""

from __future__ import annotations

import dataclasses
import functools
from collections import Counter
from collections.abc import Iterable, Sequence

import torch

LATENT_DIM = 512
PROJECTION_SEED = 0x5EED_4A12  # fixed forever: changing it changes every synthetic head

# (name, lo, hi, meaning). Every parameter is lo + (hi − lo)·Φ(u_i); the order fixes row i of M.
PARAM_SPECS: tuple[tuple[str, float, float, str], ...] = (
    # --- head -----------------------------------------------------------------------------
    ("cranium_ax", 0.160, 0.190, "cranium semi-axis along x (half width)"),
    ("cranium_ay", 0.190, 0.230, "cranium semi-axis along y (half height)"),
    ("cranium_az", 0.190, 0.220, "cranium semi-axis along z (half depth)"),
    ("jaw_width", 0.115, 0.145, "lower-face ellipsoid semi-axis x"),
    ("jaw_depth", 0.120, 0.140, "lower-face ellipsoid semi-axis z"),
    ("jaw_drop", 0.000, 0.030, "how far the jaw and chin hang below the default"),
    ("chin", 0.000, 1.000, "chin prominence (0 = receding, 1 = strong)"),
    ("nose_length", 0.022, 0.040, "nose protrusion in front of the face"),
    ("nose_width", 0.013, 0.022, "nose half width"),
    ("ear_size", 0.800, 1.200, "ear scale"),
    ("neck_radius", 0.075, 0.092, "neck radius"),
    ("skin_tone", 0.000, 1.000, "skin tone along a fixed curve, pale (0) → dark (1)"),
    # --- hair -----------------------------------------------------------------------------
    ("hair_thickness", 0.004, 0.040, "hair thickness above the scalp"),
    ("hairline_front", 0.040, 0.240, "world y of the hairline at the forehead (low = fringe)"),
    ("hairline_side", 0.035, 0.095, "world y of the hairline at the temples (the nape is 0.15 lower)"),
    ("hair_length", 0.000, 1.000, "length: short crop (0) → bob at jaw level → long (1) to y ≈ −0.49"),
    ("crown_dx", -0.120, 0.120, "sideways offset of the crown (flow origin); large |dx| = side part"),
    ("crown_dz", -0.140, 0.140, "front/back offset of the crown; back = natural fall, front = swept back"),
    ("sweep", -1.500, 1.500, "twist of the flow around the head (radians per unit height, saturating)"),
    ("curl", 0.000, 1.000, "curl strength: straight (0) → wavy → curly (1)"),
    ("curl_freq", 8.000, 26.000, "curl frequency in cycles per unit length along the strand"),
    ("melanin", 0.000, 1.000, "hair melanin: black (0) → brown → blond (1)"),
    ("red", 0.000, 1.000, "red pigment amount"),
    ("density", 0.000, 1.000, "hair coverage density (low = see-through, thin)"),
    ("texture_phase", 0.000, 1.000, "phase of the strand texture (fraction of a turn)"),
)
PARAM_NAMES: tuple[str, ...] = tuple(s[0] for s in PARAM_SPECS)
PARAM_RANGES: dict[str, tuple[float, float]] = {s[0]: (s[1], s[2]) for s in PARAM_SPECS}
NUM_PARAMS = len(PARAM_SPECS)

FAMILIES: tuple[str, ...] = (
    "short crop",
    "bob",
    "long straight",
    "long wavy/curly",
    "fringe",
    "side part",
    "swept back",
    "thin/receding",
)

# Family thresholds, on quantiles q ∈ (0, 1) of the parameters (see family_of).
THIN_SCORE_MIN = 2.25  # (1 − q_thickness) + q_hairline_front + (1 − q_density) above this
LONG_Q_MIN = 0.70  # hair_length above this: long
BOB_Q_MIN = 0.40  # hair_length above this (and not long): bob
CURLY_Q_MIN = 0.50  # curl above this: wavy/curly
FRINGE_Q_MAX = 0.20  # hairline_front quantile below this: fringe
SIDE_PART_Q = 0.15  # crown_dx quantile below this or above 1 − this: side part
SWEPT_BACK_Q_MIN = 0.80  # crown_dz quantile above this: swept back


def latent_from_seed(seed: int | Sequence[int]) -> torch.Tensor:
    """Standard-normal latent codes, one per seed.

    Args:
        seed: an int or a sequence of N ints.

    Returns:
        z: (N, 512) float32 on the CPU; row i is ``torch.randn(512)`` from
        ``torch.Generator().manual_seed(seed[i])``, so the same seed always gives the same z.
    """
    seeds = [int(seed)] if isinstance(seed, int) else [int(s) for s in seed]
    if not seeds:
        raise ValueError("latent_from_seed needs at least one seed")
    rows = []
    for s in seeds:
        g = torch.Generator().manual_seed(s)
        rows.append(torch.randn(LATENT_DIM, generator=g, dtype=torch.float32))
    return torch.stack(rows, 0)


@functools.lru_cache(maxsize=1)
def _projection_cpu64() -> torch.Tensor:
    g = torch.Generator().manual_seed(PROJECTION_SEED)
    gauss = torch.randn(LATENT_DIM, NUM_PARAMS, generator=g, dtype=torch.float64)
    q, r = torch.linalg.qr(gauss)  # q: (512, P) with orthonormal columns
    q = q * torch.sign(torch.diagonal(r)).unsqueeze(0)  # unique, platform-independent signs
    return q.t().contiguous()  # (P, 512), orthonormal rows


def projection_matrix(device: torch.device | str | None = None,
                      dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """The fixed (P, 512) projection M with orthonormal rows (M Mᵀ = I_P)."""
    return _projection_cpu64().to(device=device, dtype=dtype)


@dataclasses.dataclass
class StyleParams:
    """Style parameters of N synthetic heads; every field is an (N,) tensor (see PARAM_SPECS)."""

    cranium_ax: torch.Tensor
    cranium_ay: torch.Tensor
    cranium_az: torch.Tensor
    jaw_width: torch.Tensor
    jaw_depth: torch.Tensor
    jaw_drop: torch.Tensor
    chin: torch.Tensor
    nose_length: torch.Tensor
    nose_width: torch.Tensor
    ear_size: torch.Tensor
    neck_radius: torch.Tensor
    skin_tone: torch.Tensor
    hair_thickness: torch.Tensor
    hairline_front: torch.Tensor
    hairline_side: torch.Tensor
    hair_length: torch.Tensor
    crown_dx: torch.Tensor
    crown_dz: torch.Tensor
    sweep: torch.Tensor
    curl: torch.Tensor
    curl_freq: torch.Tensor
    melanin: torch.Tensor
    red: torch.Tensor
    density: torch.Tensor
    texture_phase: torch.Tensor

    def __len__(self) -> int:
        return int(self.cranium_ax.shape[0])

    @property
    def device(self) -> torch.device:
        return self.cranium_ax.device

    @property
    def dtype(self) -> torch.dtype:
        return self.cranium_ax.dtype

    def as_tensor(self) -> torch.Tensor:
        """All parameters stacked: (N, P) in PARAM_NAMES order."""
        return torch.stack([getattr(self, n) for n in PARAM_NAMES], -1)

    @classmethod
    def from_tensor(cls, t: torch.Tensor) -> StyleParams:
        """Inverse of :meth:`as_tensor`: t (N, P) → StyleParams."""
        if t.ndim != 2 or t.shape[-1] != NUM_PARAMS:
            raise ValueError(f"expected (N, {NUM_PARAMS}) parameters, got {tuple(t.shape)}")
        return cls(**{n: t[:, i] for i, n in enumerate(PARAM_NAMES)})

    def quantiles(self) -> torch.Tensor:
        """(N, P) quantiles q = (p − lo)/(hi − lo) ∈ (0, 1) (= Φ(u) for parameters from a latent)."""
        t = self.as_tensor()
        lo, hi = param_bounds(t.dtype, t.device)
        return (t - lo) / (hi - lo)

    def to(self, device=None, dtype=None) -> StyleParams:
        """A copy on another device / dtype (differentiable: gradients flow through the cast)."""
        return StyleParams(**{n: getattr(self, n).to(device=device, dtype=dtype) for n in PARAM_NAMES})

    def detach(self) -> StyleParams:
        return StyleParams(**{n: getattr(self, n).detach() for n in PARAM_NAMES})

    def select(self, index) -> StyleParams:
        """Heads ``index`` (int, slice, list or tensor) as a new StyleParams (a batch)."""
        if isinstance(index, int):
            index = slice(index, index + 1)
        return StyleParams(**{n: getattr(self, n)[index] for n in PARAM_NAMES})


def param_bounds(dtype=torch.float32, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """(lo, hi), each (P,): every parameter's range in PARAM_SPECS order."""
    lo = torch.tensor([s[1] for s in PARAM_SPECS], dtype=dtype, device=device)
    hi = torch.tensor([s[2] for s in PARAM_SPECS], dtype=dtype, device=device)
    return lo, hi


def params_from_latent(z: torch.Tensor) -> StyleParams:
    """Decode latents into style parameters.

    Args:
        z: (N, 512) latents (any float dtype, any device; gradients flow).

    Returns:
        StyleParams of (N,) tensors in z's dtype and device, each lo + (hi − lo)·Φ((z Mᵀ)_i).
    """
    if z.ndim != 2 or z.shape[-1] != LATENT_DIM:
        raise ValueError(f"expected latents of shape (N, {LATENT_DIM}), got {tuple(z.shape)}")
    m = projection_matrix(z.device, z.dtype)
    q = torch.special.ndtr(z @ m.t())  # (N, P), uniform on (0, 1) for z ~ N(0, I)
    lo, hi = param_bounds(z.dtype, z.device)
    return StyleParams.from_tensor(lo + (hi - lo) * q)


def params_from_seed(seed: int | Sequence[int]) -> StyleParams:
    """Shortcut: ``params_from_latent(latent_from_seed(seed))``."""
    return params_from_latent(latent_from_seed(seed))


def family_of(params: StyleParams) -> list[str]:
    """One primary hairstyle family per head, by priority rules on the continuous parameters.

    With q the quantile (position within its range, uniform over seeds) of each parameter, the
    first rule that holds wins:

    1. ``thin/receding``: (1 − q_hair_thickness) + q_hairline_front + (1 − q_density) > 2.25
       (thin, sparse hair with a high hairline; ≈ 7 % of seeds).
    2. ``long wavy/curly``: q_hair_length > 0.70 and q_curl > 0.50.
    3. ``long straight``: q_hair_length > 0.70.
    4. ``fringe``: q_hairline_front < 0.20 (the hair comes down over the forehead).
    5. ``side part``: q_crown_dx < 0.15 or > 0.85 (the flow origin sits well to one side).
    6. ``swept back``: q_crown_dz > 0.80 (the flow origin sits at the front hairline).
    7. ``bob``: q_hair_length > 0.40 (hair hangs to between ear and jaw level).
    8. ``short crop``: everything else.

    Args:
        params: StyleParams of N heads.

    Returns:
        N family names, each one of :data:`FAMILIES`.
    """
    q = params.quantiles().detach().cpu().double()
    col = {n: q[:, i] for i, n in enumerate(PARAM_NAMES)}
    out = []
    for k in range(q.shape[0]):
        c = {n: float(v[k]) for n, v in col.items()}
        thin = (1 - c["hair_thickness"]) + c["hairline_front"] + (1 - c["density"])
        if thin > THIN_SCORE_MIN:
            out.append("thin/receding")
        elif c["hair_length"] > LONG_Q_MIN:
            out.append("long wavy/curly" if c["curl"] > CURLY_Q_MIN else "long straight")
        elif c["hairline_front"] < FRINGE_Q_MAX:
            out.append("fringe")
        elif c["crown_dx"] < SIDE_PART_Q or c["crown_dx"] > 1 - SIDE_PART_Q:
            out.append("side part")
        elif c["crown_dz"] > SWEPT_BACK_Q_MIN:
            out.append("swept back")
        elif c["hair_length"] > BOB_Q_MIN:
            out.append("bob")
        else:
            out.append("short crop")
    return out


def family_shares(seeds: Iterable[int] = range(1000)) -> dict[str, float]:
    """Share of each family (in :data:`FAMILIES` order) over the given seeds; values sum to 1."""
    seeds = list(seeds)
    counts = Counter(family_of(params_from_seed(seeds)))
    return {f: counts.get(f, 0) / len(seeds) for f in FAMILIES}
