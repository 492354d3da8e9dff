"""Teachers by name, and the latent a seed names for each.

``synthetic`` (the embedded default) needs nothing; ``panohead`` needs the user's checkpoint
(official .pkl, converted in memory, or the output of ``panohair convert-panohead``) and, for
training supervision, a face-parsing ONNX model for hair masks.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from panohair.errors import InputError, require

__all__ = ["TEACHERS", "make_teacher", "seed_latent"]

TEACHERS = ("synthetic", "panohead")


def make_teacher(name: str = "synthetic", checkpoint: Path | None = None, segmenter: Path | None = None,
                 hair_class: int = 17, device="cpu"):
    """The teacher called ``name`` on ``device``; InputError for an unknown name or missing files."""
    require(name in TEACHERS, f"unknown teacher {name!r}: choose one of {', '.join(TEACHERS)}")
    if name == "synthetic":
        require(checkpoint is None, "--teacher-checkpoint is for --teacher panohead")
        from panohair.teachers.synthetic.teacher import SyntheticTeacher

        return SyntheticTeacher(device=device)
    if checkpoint is None:
        raise InputError("--teacher panohead needs --teacher-checkpoint (the official .pkl or a converted file)")
    from panohair.teachers.panohead.teacher import PanoHeadTeacher

    seg = None
    if segmenter is not None:
        from panohair.supervision.masks import load_hair_segmenter

        seg = load_hair_segmenter(segmenter, hair_class=hair_class)
    return PanoHeadTeacher(Path(checkpoint), device=device, segmenter=seg)


def seed_latent(teacher, seed: int) -> torch.Tensor:
    """The latent (1, 512) that ``seed`` names for this teacher: PanoHead's scripts draw
    ``np.random.RandomState(seed).randn(1, 512)``; the synthetic teacher uses torch's generator
    (:func:`panohair.teachers.synthetic.params.latent_from_seed`)."""
    if getattr(teacher, "name", "") == "panohead":
        return torch.from_numpy(np.random.RandomState(seed).randn(1, 512).astype(np.float32))
    from panohair.teachers.synthetic.params import latent_from_seed

    return latent_from_seed(seed)
