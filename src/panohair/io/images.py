"""Image files: PNG writing (atomic) and conversions from tensors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from panohair.io.atomic import atomic_path


def to_uint8(image) -> np.ndarray:
    """(H, W), (H, W, C) or (C, H, W) floats in [0, 1] (tensor or array) → uint8 (H, W[, C])."""
    arr = image.detach().cpu().numpy() if hasattr(image, "detach") else np.asarray(image)
    if arr.ndim == 3 and arr.shape[0] in (1, 3, 4) and arr.shape[-1] not in (1, 3, 4):
        arr = np.moveaxis(arr, 0, -1)
    if arr.ndim == 3 and arr.shape[-1] == 1:
        arr = arr[..., 0]
    if arr.dtype != np.uint8:
        arr = (np.clip(np.nan_to_num(arr), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    return arr


def save_png(path: Path, image) -> Path:
    """Write an image (see :func:`to_uint8`) as PNG, atomically. Returns ``path``."""
    with atomic_path(Path(path)) as tmp:
        Image.fromarray(to_uint8(image)).save(tmp, format="PNG")
    return Path(path)


def contact_sheet(images: list, columns: int, pad: int = 4) -> np.ndarray:
    """Tile uint8 images of equal size (H, W, 3) into one (rows·H, columns·W, 3) sheet."""
    tiles = [to_uint8(im) for im in images]
    tiles = [np.repeat(t[..., None], 3, -1) if t.ndim == 2 else t[..., :3] for t in tiles]
    h, w = tiles[0].shape[:2]
    rows = -(-len(tiles) // columns)
    sheet = np.full((rows * (h + pad) + pad, columns * (w + pad) + pad, 3), 255, np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, columns)
        sheet[pad + r * (h + pad): pad + r * (h + pad) + h, pad + c * (w + pad): pad + c * (w + pad) + w] = t
    return sheet
