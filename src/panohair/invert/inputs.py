"""Inputs of ``panohair invert``: the photo and, optionally, its camera.

Inversion fits a generative head model to one photo, so the photo must arrive in the form the model
renders: a square, colour, RGB image at the model's resolution. The camera says where the photo was
taken from, in PanoHead's 25-float convention (:mod:`panohair.geometry.cameras`); without one we
assume the frontal camera. Everything a user can get wrong here (a missing or broken file, a
grayscale or tiny photo, a camera file in the wrong shape or with a non-rigid pose) is reported as a
one-line :class:`~panohair.errors.InputError` naming the file, before any expensive work starts.
"""

from __future__ import annotations

import json
import math
import operator
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageOps, UnidentifiedImageError

from panohair.errors import InputError
from panohair.geometry.cameras import frontal_camera, split_camera_vector

MIN_RESOLUTION, MAX_RESOLUTION = 32, 2048


def load_photo(
    path: Path, resolution: int, min_size: int = 64, *, background: float = 0.82
) -> tuple[torch.Tensor, dict]:
    """Read a photo, centre-crop it to the largest square and resize it to ``resolution``².

    Returns the image (1, 3, R, R) float32 in [0, 1] and an info dict: ``source_size`` [w, h] and
    ``crop`` [left, top, right, bottom] in pixels of the upright (EXIF-rotated) source,
    ``resolution`` R and ``mode``, the source PIL mode. Transparent pixels are composited over
    grey ``background`` (0..1).
    """
    try:
        resolution = operator.index(resolution)
    except TypeError:
        raise InputError(f"resolution must be an integer, got {resolution!r}") from None
    if not MIN_RESOLUTION <= resolution <= MAX_RESOLUTION:
        raise InputError(
            f"resolution must be within [{MIN_RESOLUTION}, {MAX_RESOLUTION}], got {resolution}"
        )
    path = Path(path)
    if not path.exists():
        raise InputError(f"photo {path} does not exist")
    if not path.is_file():
        raise InputError(f"photo {path} is not a file")
    try:
        with Image.open(path) as src:
            mode = src.mode
            # load() inside the try: PIL decodes lazily, so a truncated file only fails here.
            src.load()
            img = ImageOps.exif_transpose(src)
    except UnidentifiedImageError:
        raise InputError(f"photo {path} is not an image (PIL cannot identify it)") from None
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError) as e:
        raise InputError(f"photo {path} cannot be decoded: {e}") from None

    w, h = img.size
    if min(w, h) < min_size:
        raise InputError(
            f"photo {path} is too small: {w}x{h}, need at least {min_size} px on the shorter side"
        )
    if img.mode in ("P", "PA"):
        # A palette can hold colours or only greys; only the expanded pixels tell which.
        img = img.convert("RGBA")
        rgb = np.asarray(img)[..., :3]
        if (rgb[..., 0] == rgb[..., 1]).all() and (rgb[..., 1] == rgb[..., 2]).all():
            raise InputError(f"photo {path} is a grayscale palette image; a colour photo is needed")
    elif len([b for b in img.getbands() if b not in ("A", "a")]) == 1:
        # 1, L, LA, I, I;16*, F: the model renders colour, so a grey photo cannot be matched.
        raise InputError(
            f"photo {path} is a grayscale image (mode {img.mode}); a colour photo is needed"
        )
    has_alpha = bool({"A", "a"} & set(img.getbands()))
    try:
        img = img.convert("RGBA" if has_alpha else "RGB")
    except ValueError as e:
        raise InputError(f"photo {path} has an unsupported colour mode {img.mode}: {e}") from None

    s = min(w, h)
    left, top = (w - s) // 2, (h - s) // 2
    crop = [left, top, left + s, top + s]
    # PIL's LANCZOS widens its kernel by the reduction factor (antialiased, area-like when
    # shrinking) and resamples RGBA premultiplied, so transparent colours do not bleed in.
    img = img.resize((resolution, resolution), Image.LANCZOS, box=tuple(crop))
    arr = np.asarray(img, dtype=np.float32) / 255.0
    if arr.shape[-1] == 4:
        # Compositing after the resize equals compositing before it: both are linear in the
        # premultiplied colour, and this way a fully transparent pixel is exactly `background`.
        alpha = arr[..., 3:]
        arr = arr[..., :3] * alpha + background * (1.0 - alpha)
    image = torch.from_numpy(np.clip(arr, 0.0, 1.0)).permute(2, 0, 1).unsqueeze(0).contiguous()
    info = {"source_size": [w, h], "crop": crop, "resolution": resolution, "mode": mode}
    return image, info


def _pick_label(labels, image_name: str | None, bad) -> tuple[object, str]:
    """The (numbers, entry name) of the dataset.json entry for ``image_name``."""
    if not isinstance(labels, list) or not all(
        isinstance(e, (list, tuple)) and len(e) == 2 and isinstance(e[0], str) for e in labels
    ):
        raise bad('"labels" must be a list of [file name, 25 numbers] pairs')
    if not labels:
        raise bad('"labels" is empty')
    if len(labels) == 1:
        return labels[0][1], labels[0][0]
    if image_name is None:
        raise bad(f"{len(labels)} entries and no image name to pick one by")
    want = Path(image_name).name
    hits = [e for e in labels if Path(e[0]).name == want]
    if not hits:
        raise bad(f"{len(labels)} entries and none is named like the image {want}")
    if len(hits) > 1:
        raise bad(f"{len(hits)} entries are named {want}; cannot tell which one is meant")
    return hits[0][1], hits[0][0]


def load_camera(path: Path | None, image_name: str | None = None) -> tuple[torch.Tensor, str]:
    """Read a camera: (1, 25) float32 (cam2world 4x4 row-major, then normalised K 3x3) and a
    description for the log.

    ``path`` holds a list of 25 numbers, ``{"camera": [...]}``, or a PanoHead/EG3D dataset.json
    (``{"labels": [[name, [...]], ...]}``; with several entries the one whose file name matches
    ``image_name``'s is used). ``None`` gives the frontal camera.
    """
    if path is None:
        return frontal_camera(1), "frontal (default)"
    path = Path(path)

    def bad(problem: str) -> InputError:
        return InputError(f"camera file {path}: {problem}")

    if not path.is_file():
        raise InputError(f"camera file {path} does not exist")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise bad(f"not valid JSON ({e})") from None
    description = f"from {path}"
    if isinstance(data, dict) and "labels" in data:
        values, name = _pick_label(data["labels"], image_name, bad)
        description += f" (dataset.json entry {name})"
    elif isinstance(data, dict) and "camera" in data:
        values = data["camera"]
    elif isinstance(data, list):
        values = data
    else:
        raise bad('expected a list of 25 numbers, {"camera": [...]} or a dataset.json with "labels"')

    expected = "expected 25 numbers (4x4 cam2world + 3x3 intrinsics)"
    if not isinstance(values, list) or len(values) != 25:
        got = len(values) if isinstance(values, list) else f"a {type(values).__name__}"
        raise bad(f"{expected}, got {got}")
    # bool is an int to Python but never a meaningful matrix entry.
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise bad(f"{expected}, some entries are not numbers")
    c = torch.tensor(values, dtype=torch.float64).reshape(1, 25)
    if not torch.isfinite(c).all():
        raise bad("the camera has non-finite values")
    m, K = (t[0] for t in split_camera_vector(c))
    R = m[:3, :3]
    err = (R.T @ R - torch.eye(3, dtype=R.dtype)).abs().max().item()
    det = torch.linalg.det(R).item()
    # A reflection (det -1) is orthonormal but mirrors the image: not a camera pose either.
    if err > 1e-3 or det < 0:
        raise bad(f"cam2world rotation is not orthonormal with det +1 "
                  f"(max |R^T R - I| = {err:.3g}, det {det:.3g})")
    if (m[3] - torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=m.dtype)).abs().max() > 1e-4:
        raise bad(f"the last row of cam2world must be (0, 0, 0, 1), got {m[3].tolist()}")
    bad_row = (K[2] - torch.tensor([0.0, 0.0, 1.0], dtype=K.dtype)).abs().max() > 1e-4
    if bad_row or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise bad(f"intrinsics need positive focal lengths and last row (0, 0, 1), got {K.tolist()}")
    return c.float(), description


def camera_yaw_degrees(camera: torch.Tensor) -> float:
    """Yaw about the world y axis relative to the frontal camera, degrees in [-180, 180].

    camera: (1, 25) or (25,). Measured from the viewing direction (not the position, so it does
    not depend on where the camera looks at): frontal is 0, a camera on the +x side looking toward
    -x is +90, matching ``yaw_pitch_pose``'s yaw.
    """
    m, _ = split_camera_vector(camera.reshape(1, 25).double())
    back = -m[0, :3, 2]  # from the head toward the camera
    return math.degrees(math.atan2(back[0].item(), back[2].item()))
