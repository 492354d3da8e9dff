"""Small student checkpoints for end-to-end command tests."""

from pathlib import Path

import torch

from panohair.io.checkpoints import save_checkpoint
from panohair.student.model import Student, StudentConfig


def all_hair_student(path: Path, hidden: int = 32) -> Path:
    """Write a random-weight student whose every point is hair (so its head, a sphere at
    geometric initialisation, always has a hair volume); returns ``path``."""
    torch.manual_seed(0)
    model = Student(StudentConfig(hidden=hidden))
    with torch.no_grad():
        model.head_hair.weight.zero_()
        model.head_hair.bias.fill_(5.0)
    save_checkpoint(path, {f"student.{k}": v for k, v in model.state_dict().items()},
                    {"kind": "panohair-student", "student": model.config_dict()})
    return path
