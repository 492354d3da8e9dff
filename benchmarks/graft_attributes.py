"""A student checkpoint with one run's geometry and another student's labels, orientations and colour.

    .venv/bin/python benchmarks/graft_attributes.py GEOMETRY OUT --attributes C

GEOMETRY is a training or student checkpoint (e.g. ``docs/training/sdf_experts/checkpoint``, a
geometry warm-up alone, whose label and orientation trunk never trained); OUT gets its geometry
trunk, SDF readout and β, with the attribute trunk, label, orientation and colour heads of
``--attributes`` (the eighth student's start was the seventh's, ``docs/training/orientation/student``).
The colour head reads the geometry trunk, so on a new trunk it is untrained: the result measures
a geometry with the labels and orientations it would be read with, and is the start of an
``--attributes-only`` run that fits them and the colour to it (docs/known_limits.md), not a
student to ship as it is.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from panohair.errors import InputError
from panohair.io.checkpoints import load_checkpoint, save_checkpoint
from panohair.train.trainer import student_checkpoint_info

GRAFTED = ("student.mlp_attributes.", "student.head_hair.", "student.head_orient.", "student.head_rgb.")
"""Tensors taken from ``--attributes``; everything else comes from GEOMETRY."""
KINDS = ("panohair-student-training", "panohair-student")


def graft(geometry: Path, attributes: Path, out: Path) -> Path:
    tensors, meta = load_checkpoint(geometry)
    donor, donor_meta = load_checkpoint(attributes)
    for path, m in ((geometry, meta), (attributes, donor_meta)):
        if m.get("kind") not in KINDS:
            raise InputError(f"{path} is not a panohair student or training checkpoint")
    mine = {k: v for k, v in tensors.items() if k.startswith("student.") and not k.startswith(GRAFTED)}
    theirs = {k: v for k, v in donor.items() if k.startswith(GRAFTED)}
    shapes = {k: tuple(v.shape) for k, v in tensors.items() if k.startswith(GRAFTED)}
    if shapes != {k: tuple(v.shape) for k, v in theirs.items()}:
        raise InputError(f"{attributes}: its attribute trunk does not fit {geometry}'s student (--hidden, feature_dim)")
    info = student_checkpoint_info(
        meta, f"geometry from {geometry}; attribute trunk, label, orientation and colour heads from {attributes}")
    return save_checkpoint(out, {**mine, **theirs}, info)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("geometry", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--attributes", type=Path, required=True)
    args = ap.parse_args()
    try:
        print("wrote", graft(args.geometry, args.attributes, args.out))
    except InputError as e:
        sys.exit(f"error: {e}")


if __name__ == "__main__":
    main()
