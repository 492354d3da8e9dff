"""PanoHead's tri-grid decoder (OSGDecoder, reference/panohead.md §7).

The three plane features are averaged (by :func:`panohair.student.trigrid.sample_trigrid`, which
implements PanoHead's plane order and sampling, §6), then a two-layer MLP:

    f̄ (32) → FC(32 → 64) → Softplus(β = 1) → FC(64 → 1 + 32)

with the equalised run-time gains lr_mul/√fan_in on both weights (§3). Output 0 is the raw
density σ_raw; outputs 1..32 are the features, kept linear for ``decoder_activation = none``
(the released model), ``sigmoid``·1.002 − 0.001 (EG3D) or lrelu·√2. View directions are unused.
"""

from __future__ import annotations

import math
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from panohair.teachers.panohead.networks import FullyConnectedLayer

__all__ = ["DECODER_ACTIVATIONS", "OSGDecoder"]

DECODER_ACTIVATIONS = ("none", "sigmoid", "lrelu")


class OSGDecoder(nn.Module):
    """Mean plane feature (N, M, C) → {"sigma": (N, M, 1) raw density, "rgb": (N, M, 32) features}.

    ``net`` is an ``nn.Sequential`` (FC, Softplus, FC) so that the keys are the official
    ``decoder.net.0.*`` and ``decoder.net.2.*``.
    """

    official_class: ClassVar[str] = "OSGDecoder"

    def __init__(self, n_features: int = 32, hidden_dim: int = 64, output_dim: int = 32,
                 lr_multiplier: float = 1.0, activation: str = "none"):
        super().__init__()
        if activation not in DECODER_ACTIVATIONS:
            raise ValueError(f"decoder_activation must be one of {DECODER_ACTIVATIONS}, got {activation!r}")
        self.hidden_dim = hidden_dim
        self.output_dim = output_dim
        self.activation = activation
        self.net = nn.Sequential(
            FullyConnectedLayer(n_features, hidden_dim, lr_multiplier=lr_multiplier),
            nn.Softplus(),
            FullyConnectedLayer(hidden_dim, 1 + output_dim, lr_multiplier=lr_multiplier),
        )

    def forward(self, features: Tensor) -> dict[str, Tensor]:
        """features: (N, M, C) plane-averaged tri-grid features."""
        n, m, c = features.shape
        x = self.net(features.reshape(n * m, c)).reshape(n, m, -1)
        rgb = x[..., 1:]
        if self.activation == "sigmoid":
            rgb = torch.sigmoid(rgb) * (1 + 2 * 0.001) - 0.001
        elif self.activation == "lrelu":
            rgb = F.leaky_relu(rgb, 0.2) * math.sqrt(2)
        return {"rgb": rgb, "sigma": x[..., 0:1]}
