"""Turning a user's ``--device`` string into a torch device, with a one-line error."""

from __future__ import annotations

import torch

from panohair.errors import InputError


def resolve_device(name: str) -> torch.device:
    """torch.device for ``name`` ("cpu", "cuda", "cuda:1", …) or InputError if it is unusable."""
    try:
        device = torch.device(name)
        torch.empty(0, device=device)
    except (RuntimeError, ValueError, AssertionError) as exc:
        raise InputError(f"device {name!r} is not available ({str(exc).splitlines()[0]})") from None
    return device
