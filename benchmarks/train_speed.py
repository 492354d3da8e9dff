"""Training speed at the shipped configuration, split into teacher and student time.

Times ``Trainer.train_step`` itself (distillation steps) with one latent per step (the paper's
schedule, the baseline) and with ``--steps-per-latent 3`` (the shipped run's), in the same run:
seconds per step, steps per second, the share of a step spent producing the teacher's supervision
(tri-grid, renders, Gabor maps) and the ratio. Also the seconds per seed-view of `panohair eval`'s
student pass.

    .venv/bin/python benchmarks/train_speed.py [--steps 6] [--panohead-layout]

``--panohead-layout`` has the teacher hand out its tri-grids in PanoHead's (C, D, H, W) memory
layout instead of channels-innermost (:func:`panohair.student.trigrid.sampling_layout`): the
baseline for what the layout saves the student's part of a step.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

from panohair.config import TrainConfig
from panohair.eval.evaluate import student_views
from panohair.geometry.cameras import standard_views
from panohair.train.trainer import Trainer


def time_steps(cfg: TrainConfig, steps: int) -> tuple[Trainer, float, float]:
    """(trainer, seconds per step, of which the teacher's batch) over ``steps`` steps after one
    uncounted step (which warms caches and starts a block)."""
    trainer = Trainer(cfg)
    batch, spent = trainer._distillation_batch, []

    def timed(step, g):
        t0 = time.perf_counter()
        out = batch(step, g)
        spent.append(time.perf_counter() - t0)
        return out

    trainer._distillation_batch = timed
    trainer.train_step()
    spent.clear()
    t0 = time.perf_counter()
    for _ in range(steps):
        trainer.train_step()
    return trainer, (time.perf_counter() - t0) / steps, sum(spent) / steps


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=6, help="counted steps per setting (a multiple of 3)")
    ap.add_argument("--panohead-layout", action="store_true", help="tri-grids in PanoHead's memory layout (baseline)")
    args = ap.parse_args()
    if args.panohead_layout:
        import panohair.teachers.synthetic.teacher as synthetic_teacher

        synthetic_teacher.sampling_layout = lambda trigrid: trigrid.contiguous()
    with tempfile.TemporaryDirectory() as tmp:
        base = TrainConfig(out=Path(tmp), warmup_steps=0)
        per_step = {}
        for r in (1, 3):
            cfg = replace(base, out=Path(tmp) / f"r{r}", steps_per_latent=r)
            trainer, total, t_teacher = time_steps(cfg, args.steps)
            per_step[r] = total
            print(f"train step, steps_per_latent {r} ({cfg.views} views, student {cfg.student_resolution}², "
                  f"teacher {cfg.teacher_resolution}², {cfg.coarse_samples}+{cfg.fine_samples} samples, torch threads "
                  f"{torch.get_num_threads()}): {total:.2f} s/step = {1 / total:.3f} steps/s; teacher {t_teacher:.2f} s "
                  f"({100 * t_teacher / total:.0f} %), student {total - t_teacher:.2f} s")
        print(f"steps_per_latent 3 vs 1: {per_step[1] / per_step[3]:.2f}x the steps per second")
        z = torch.randn(1, 512, generator=torch.Generator().manual_seed(1000))
        trigrid = trainer.teacher.trigrid(z)
        cams = standard_views(1000, 5)
        t0 = time.perf_counter()
        student_views(trainer.model, trigrid, cams, 256)
        per_view = (time.perf_counter() - t0) / 5
        print(f"eval student pass at 256²: {per_view:.2f} s per view; the standard set (500 views) ≈ {500 * per_view / 60:.1f} min")


if __name__ == "__main__":
    main()
