"""Training speed at the default configuration, split into teacher and student time.

Prints seconds per step, steps per second, and the share of a step spent producing the teacher's
supervision (tri-grid, renders, Gabor maps) against the student's render, losses and backward
pass, measured in the same run. Also the seconds per seed-view of `panohair eval`'s student pass.

    .venv/bin/python benchmarks/train_speed.py [--steps 5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from panohair.config import TrainConfig
from panohair.eval.evaluate import student_views
from panohair.geometry.cameras import sample_overlapping_views, standard_views
from panohair.train.losses import total_loss
from panohair.train.trainer import (
    Trainer,
    distillation_terms,
    step_generator,
    teacher_targets,
)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = TrainConfig(out=Path(tmp))
        trainer = Trainer(cfg)
        teacher_s, student_s = [], []
        for step in range(args.steps + 1):  # the first step warms up caches and is not counted
            g = step_generator(cfg.seed, 0, step)
            z = torch.randn(cfg.latents_per_step, 512, generator=g)
            cams = sample_overlapping_views(cfg.views, g)
            t0 = time.perf_counter()
            with torch.no_grad():
                trigrid = trainer.teacher.trigrid(z)
            targets = teacher_targets(trainer.teacher, z, cams, cfg.teacher_resolution, cfg.student_resolution)
            t1 = time.perf_counter()
            terms, _ = distillation_terms(trainer.model, trainer.teacher, z, trigrid, cams, targets, cfg, g)
            loss = total_loss(terms, trainer.weights, step)
            trainer.optimizer.zero_grad()
            loss.backward()
            trainer.optimizer.step()
            t2 = time.perf_counter()
            if step:
                teacher_s.append(t1 - t0)
                student_s.append(t2 - t1)
        t_teacher = sum(teacher_s) / len(teacher_s)
        t_student = sum(student_s) / len(student_s)
        total = t_teacher + t_student
        print(f"train step ({cfg.views} views, student {cfg.student_resolution}², teacher {cfg.teacher_resolution}², "
              f"{cfg.coarse_samples}+{cfg.fine_samples} samples, torch threads {torch.get_num_threads()}): "
              f"{total:.2f} s/step = {1 / total:.3f} steps/s; teacher {t_teacher:.2f} s, student {t_student:.2f} s, "
              f"teacher/student ratio {t_teacher / t_student:.2f}x")
        z = torch.randn(1, 512, generator=torch.Generator().manual_seed(1000))
        trigrid = trainer.teacher.trigrid(z)
        cams = standard_views(1000, 5)
        t0 = time.perf_counter()
        student_views(trainer.model, trigrid, cams, 256)
        per_view = (time.perf_counter() - t0) / 5
        print(f"eval student pass at 256²: {per_view:.2f} s per view; the standard set (500 views) ≈ {500 * per_view / 60:.1f} min")


if __name__ == "__main__":
    main()
