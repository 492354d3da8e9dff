"""How far the student's orientation head is from what its features allow: an oracle fit.

    .venv/bin/python benchmarks/orientation_ceiling.py [--checkpoint C] [--seeds 1000-1002]
        [--train-seeds 3000-3039] [--iterations 4000] [--wide]

Angle3D (eval/metrics.py) is read at the student's own surface hair points, as ``panohair eval``
does (the seeds' standard views at 128²). The baseline is the checkpoint's orientation head there.
The oracle refits a copy of the orientation trunk and head (``--wide``: a fresh 3 × 256 MLP
instead) directly to the synthetic teacher's TRUE 3D orientations at the student's surface hair
points of ``--train-seeds`` (4 standard views each at 96²; sign-free loss 1 − (ô·o)²), features
fixed, and is evaluated on ``--seeds``. The student never sees 3D orientations in training
(the paper supervises 2D Gabor maps only), so the oracle bounds what more distillation of this
head can reach at this surface: what it misses, the features at those points do not determine.
Also printed: the truth's and the student's |ô·n̂| against the student's normals (L_tan's
reference) and the angle between the student's and the true normals.
"""

from __future__ import annotations

import argparse
import copy
import json
import time

import torch
import torch.nn.functional as F
from torch import nn

from panohair.eval.evaluate import load_student, parse_seeds, student_views
from panohair.eval.metrics import angle3d_deg, tangential_error
from panohair.geometry.cameras import standard_views
from panohair.teachers.synthetic.params import latent_from_seed
from panohair.teachers.synthetic.teacher import SyntheticTeacher


def surface_samples(model, teacher, seeds: list[int], views: int, resolution: int) -> dict[str, torch.Tensor]:
    """At the student's surface hair points of each seed's standard views: features f (M, C), true
    orientation t (M, 3), the student's orientation o (M, 3), its normal n and the true normal."""
    out: dict[str, list] = {k: [] for k in ("f", "t", "o", "n", "n_true")}
    for seed in seeds:
        z = latent_from_seed(seed)
        tg = teacher.trigrid(z)
        sv = student_views(model, tg, standard_views(seed, views), resolution)
        m = sv["hit"] & (sv["hair_prob"] > 0.5)
        p = sv["points"][m][None]
        heads = teacher.heads(z)
        with torch.no_grad():
            out["f"].append(model._features(tg, p)[0])
            out["t"].append(heads.orientation(p)[0])
        out["n_true"].append(heads.normal(p)[0].detach())
        out["o"].append(sv["orientation"][m])
        out["n"].append(sv["normal"][m])
    return {k: torch.cat(v) for k, v in out.items()}


def fit(net: nn.Module, train: dict, iterations: int, batch: int = 8192, lr: float = 1e-3) -> None:
    g = torch.Generator().manual_seed(0)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    for _ in range(iterations):
        idx = torch.randint(len(train["f"]), (batch,), generator=g)
        o = F.normalize(net(train["f"][idx]), dim=-1)
        loss = 1 - (o * train["t"][idx]).sum(-1).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--seeds", default="1000-1002")
    ap.add_argument("--train-seeds", default="3000-3039")
    ap.add_argument("--iterations", type=int, default=4000)
    ap.add_argument("--wide", action="store_true", help="refit a fresh 3 x 256 MLP instead of the head's copy")
    args = ap.parse_args()
    torch.manual_seed(0)
    model, _ = load_student(args.checkpoint, "cpu")
    teacher = SyntheticTeacher()
    t0 = time.perf_counter()
    ev = surface_samples(model, teacher, parse_seeds(args.seeds), 5, 128)
    tr = surface_samples(model, teacher, parse_seeds(args.train_seeds), 4, 96)
    gather_s = time.perf_counter() - t0
    if args.wide:
        width = model.config.feature_dim
        layers: list[nn.Module] = []
        for _ in range(3):
            layers += [nn.Linear(width, 256), nn.Softplus()]
            width = 256
        net = nn.Sequential(*layers, nn.Linear(width, 3))
    else:
        net = nn.Sequential(copy.deepcopy(model.mlp_attributes), copy.deepcopy(model.head_orient))
    net_before = angle3d_deg(net(ev["f"]).detach(), ev["t"]) if not args.wide else None
    t1 = time.perf_counter()
    fit(net, tr, args.iterations)
    with torch.no_grad():
        oracle_eval = angle3d_deg(net(ev["f"]), ev["t"])
        oracle_train = angle3d_deg(net(tr["f"][:50000]), tr["t"][:50000])
    report = {
        "eval_points": len(ev["f"]), "train_points": len(tr["f"]),
        "student_angle3d_deg": angle3d_deg(ev["o"], ev["t"]),
        "oracle_angle3d_deg": oracle_eval, "oracle_train_angle3d_deg": oracle_train,
        "oracle_net": "3 x 256 fresh" if args.wide else "copy of the student's orientation trunk and head",
        "student_head_copy_before_fit_deg": net_before,
        "truth_tangential_vs_student_normal": tangential_error(ev["t"], ev["n"]),
        "student_tangential": tangential_error(ev["o"], ev["n"]),
        "student_normal_vs_true_normal_deg": angle3d_deg(ev["n"], ev["n_true"]),
        "gather_s": round(gather_s, 1), "fit_s": round(time.perf_counter() - t1, 1),
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
