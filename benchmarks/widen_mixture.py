"""A student checkpoint whose SDF mixture has twice the experts, the same function (the tenth's start).

    .venv/bin/python benchmarks/widen_mixture.py CHECKPOINT OUT [--noise 1e-5]

CHECKPOINT is a training or student checkpoint with ``--sdf-experts`` K > 0 (the tenth student
grew ``docs/training/sdf_experts_9000/checkpoint``, K = 8); OUT gets a student checkpoint with 2K
(:func:`panohair.student.widen.duplicate_sdf_experts`), to start a run with ``panohair train
--init OUT --sdf-experts 2K``. Prints the largest SDF change at 20,000 points of seed 1000's box.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from panohair.errors import InputError


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--noise", type=float, default=1e-5)
    args = ap.parse_args()
    from panohair.eval.evaluate import load_student
    from panohair.io.checkpoints import save_checkpoint
    from panohair.student.widen import duplicate_sdf_experts
    from panohair.teachers.registry import seed_latent
    from panohair.teachers.synthetic.teacher import SyntheticTeacher
    from panohair.train.trainer import student_checkpoint_info

    try:
        model, meta = load_student(args.checkpoint, "cpu")
        grown = duplicate_sdf_experts(model, args.noise)
        info = student_checkpoint_info(
            meta, f"{args.checkpoint} with each SDF expert duplicated (readout noise {args.noise})",
            student=grown.config_dict())
        path = save_checkpoint(args.out, {f"student.{k}": v for k, v in grown.state_dict().items()}, info)
    except InputError as e:
        sys.exit(f"error: {e}")
    teacher = SyntheticTeacher()
    with torch.no_grad():
        trigrid = teacher.trigrid(seed_latent(teacher, 1000))
        points = (torch.rand(1, 20000, 3, generator=torch.Generator().manual_seed(0)) * 2 - 1) * 0.5
        change = (grown.sdf(trigrid, points) - model.sdf(trigrid, points)).abs().max()
    print(f"wrote {path}: {model.config.sdf_experts} → {grown.config.sdf_experts} experts; "
          f"largest SDF change at 20,000 box points of seed 1000: {float(change):.2e}")


if __name__ == "__main__":
    main()
