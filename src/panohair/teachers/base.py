"""The Teacher protocol: what distillation, evaluation and inversion need from a generative head.

A teacher maps latents z (N, z_dim) and PanoHead cameras (N, 25) (one camera per latent, batch
aligned) to the supervision of the paper's Eq. 2, PH(z, C) → (T_f, I⁺, D), plus the hair mask I_M
and, from I⁺, the Gabor orientation map I_O with its confidence. Images are RGB in [0, 1]
(PanoHead's [-1, 1] is converted at its boundary); masks in [0, 1]; angles per DESIGN.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from torch import Tensor

from panohair.supervision.gabor import GaborResult


@dataclass
class TeacherRender:
    """One render per (latent, camera) pair at S × S.

    image: (N, 3, S, S) I⁺ in [0, 1]. hair_mask, face_mask, background: (N, 1, S, S), summing to 1.
    gabor: Gabor orientation map of ``image`` (theta, confidence, … each (N, S, S)), or None.
    extras: teacher-specific maps, e.g. the synthetic teacher's exact ``depth`` (N, 1, S, S),
    ``theta_true`` and ``theta_weight`` (N, S, S), ``surface_points`` (N, S·S, 3), ``hit`` (N, S·S);
    ``cameras`` (N, 25) where the image was rendered from other cameras than those asked for
    (PanoHead's camera offset).
    """

    image: Tensor
    hair_mask: Tensor
    face_mask: Tensor
    background: Tensor
    gabor: GaborResult | None = None
    extras: dict[str, Tensor] = field(default_factory=dict)


@runtime_checkable
class Teacher(Protocol):
    name: str
    z_dim: int

    def trigrid(self, z: Tensor) -> Tensor:
        """Tri-grid features (N, 3, 32, D, 256, 256) in PanoHead's layout (student/trigrid.py)."""

    def render(self, z: Tensor, cameras: Tensor, resolution: int = 512, gabor: bool = True) -> TeacherRender:
        """I⁺, masks and (optionally) the Gabor map for each latent seen by its camera."""

    def density(self, z: Tensor, points: Tensor) -> Tensor:
        """Volume density (N, M) at world points (N, M, 3), the target of the density loss."""

    def surface_density(self, beta: float) -> float:
        """The density at which the teacher's surface lies (inside where density is above it),
        for ``density(..., beta=beta)``: the target of the occupancy term."""
