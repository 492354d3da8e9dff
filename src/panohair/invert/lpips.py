"""LPIPS (Zhang et al. 2018, the AlexNet variant) from weights the user supplies, for inversion.

The perceptual term PTI uses needs trained network weights, which panohair cannot download or
ship; with ``panohair invert --lpips WEIGHTS.safetensors`` it is added to stage 1 and 2's loss.
The file holds the AlexNet convolutions under torchvision's names (``features.{0,3,6,8,10}.weight``
and ``.bias``) and the LPIPS linear heads under the lpips package's (``lin{0..4}.model.1.weight``,
(1, C, 1, 1)), as safetensors: never a pickle. A user converts the published files once, e.g.

    python -c "import torch, safetensors.torch as st; a = torch.load('alexnet.pth', weights_only=True);
               l = torch.load('alex.pth', weights_only=True); st.save_file({**{k: v for k, v in a.items()
               if k.startswith('features.')}, **l}, 'lpips_alex.safetensors')"

Distance: d(x, y) = Σ_l mean_hw( w_l · (f̂_l(x) − f̂_l(y))² ), f̂ the channel-normalised features
after each of AlexNet's five ReLUs, inputs scaled to [−1, 1] and shifted/scaled as LPIPS does.
Images (N, 3, H, W) in [0, 1], H, W ≥ 32.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from panohair.errors import InputError

__all__ = ["LPIPS", "load_lpips"]

# (in, out, kernel, stride, padding) of AlexNet's convolutions, torchvision's feature indices.
_CONVS = {0: (3, 64, 11, 4, 2), 3: (64, 192, 5, 1, 2), 6: (192, 384, 3, 1, 1), 8: (384, 256, 3, 1, 1),
          10: (256, 256, 3, 1, 1)}
_SHIFT = (-0.030, -0.088, -0.188)
_SCALE = (0.458, 0.448, 0.450)


class LPIPS(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.features = nn.ModuleDict({str(i): nn.Conv2d(c_in, c_out, k, s, p)
                                       for i, (c_in, c_out, k, s, p) in _CONVS.items()})
        self.lins = nn.ParameterList([nn.Parameter(torch.zeros(1, c[1], 1, 1)) for c in _CONVS.values()])
        self.register_buffer("shift", torch.tensor(_SHIFT).view(1, 3, 1, 1))
        self.register_buffer("scale", torch.tensor(_SCALE).view(1, 3, 1, 1))

    def _taps(self, x: Tensor) -> list[Tensor]:
        x = ((x * 2 - 1) - self.shift) / self.scale
        taps = []
        for i in _CONVS:
            if i in (3, 6):  # AlexNet's max-pools precede conv2 and conv3
                x = F.max_pool2d(x, 3, 2)
            x = F.relu(self.features[str(i)](x))
            taps.append(x)
        return taps

    def forward(self, x: Tensor, y: Tensor) -> Tensor:
        """Mean LPIPS distance of the pairs (x[i], y[i]): a scalar."""
        if x.shape != y.shape or x.ndim != 4 or x.shape[1] != 3 or min(x.shape[-2:]) < 32:
            raise ValueError(f"LPIPS needs two equal (N, 3, H>=32, W>=32) batches, got {tuple(x.shape)}, {tuple(y.shape)}")
        total = x.new_zeros(())
        for fx, fy, w in zip(self._taps(x), self._taps(y), self.lins):
            nx = fx / (fx.norm(dim=1, keepdim=True) + 1e-10)
            ny = fy / (fy.norm(dim=1, keepdim=True) + 1e-10)
            total = total + (w * (nx - ny) ** 2).sum(1).mean()
        return total


def load_lpips(path: Path, device="cpu") -> LPIPS:
    """LPIPS with the weights of a safetensors file (module doc); InputError naming the problem
    for a missing or unreadable file, a missing key or a wrong shape."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise InputError(f"LPIPS weights {path} do not exist")
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise InputError(f"LPIPS weights {path} are not a readable safetensors file ({exc})") from None
    model = LPIPS()
    wanted = {f"features.{i}.{p}": getattr(model.features[str(i)], p).shape for i in _CONVS for p in ("weight", "bias")}
    wanted.update({f"lin{k}.model.1.weight": w.shape for k, w in enumerate(model.lins)})
    for key, shape in wanted.items():
        if key not in tensors:
            raise InputError(f"LPIPS weights {path} lack {key}")
        if tuple(tensors[key].shape) != tuple(shape):
            raise InputError(f"LPIPS weights {path}: {key} is {tuple(tensors[key].shape)}, expected {tuple(shape)}")
    with torch.no_grad():
        for i in _CONVS:
            model.features[str(i)].weight.copy_(tensors[f"features.{i}.weight"])
            model.features[str(i)].bias.copy_(tensors[f"features.{i}.bias"])
        for k, w in enumerate(model.lins):
            w.copy_(tensors[f"lin{k}.model.1.weight"])
    return model.to(device).eval().requires_grad_(False)
