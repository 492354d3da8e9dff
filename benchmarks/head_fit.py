"""The head model's fit against the synthetic teacher's true skull, and the skin it was fitted to.

    .venv/bin/python benchmarks/head_fit.py [--seeds 1000-1019] [--resolution 512] [--checkpoint C]
        [--head-fit teacher|shell]

Per seed, after the extraction (the student's head mesh, labels and the head model placed as
``panohair extract`` places it: volume/head_fit.py, then volume/under_hair.py):

- ``face``, ``side``: the true SDF at the student's skin vertices above the jaw (y > −0.05) on the
  face (z > 0.1) and on the sides (|x| > 0.12), median: positive where the student's skin lies
  outside the true head, negative inside it;
- ``shell``: the same at the hair vertices the fit reads as the crown's shell (above the cranium
  centre, more than SHELL_GAP from any skin);
- ``scalp``: the true head SDF at the placed model's scalp vertices, median, and the share deeper
  than 3 mm inside the true skull (what benchmarks/strands.py counts as a strand entering the head);
- ``T``: the fitted hair thickness against the true one, and the fitted stretch.

``--head-fit`` as in ``panohair extract``: teacher (the default) fits to the student's points
moved onto the teacher's surface, shell to the student's points themselves (volume/head_fit.py);
``face``, ``side`` and ``shell`` are the student's surface either way.

All lengths in mm of world units (10⁻³; the strand figures' unit). The last line gives, over
the seeds, the correlation of ``face``, ``shell``, ``scalp`` and the fitted thickness's error with
the true hair thickness, and their means under thin (< 16 mm) and thick (> 30 mm) hair: whether
the student's surfaces, and so the fit, move with the hair.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1000-1019")
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--head-fit", choices=("teacher", "shell"), default="teacher")
    args = ap.parse_args()

    from panohair.config import HeadOptions
    from panohair.eval.evaluate import parse_seeds
    from panohair.extract.pipeline import extract_seed, setup_extraction, teacher_surface
    from panohair.teachers.synthetic.fields import SyntheticHeads
    from panohair.volume.head_fit import fit_to_hair_shell, shell_mask

    setup = setup_extraction(HeadOptions(resolution=args.resolution, checkpoint=args.checkpoint, head_fit=args.head_fit))
    rows = []
    for seed in parse_seeds(args.seeds):
        heads = SyntheticHeads.from_seed(seed)
        ex, _ = extract_seed(setup, seed)
        v, hair = ex.head.vertices, ex.head.hair >= 0.5
        surface = teacher_surface(setup.teacher, ex.z) if args.head_fit == "teacher" else None
        _, fit = fit_to_hair_shell(setup.scalp, ex.head, surface=surface)  # again, for its thickness (the extraction keeps the stretch)
        scalp = torch.from_numpy(ex.scalp.vertices[ex.scalp.scalp_vertex_mask]).float()
        with torch.no_grad():
            true = heads.sdf(torch.from_numpy(v).float()[None])[0].numpy()
            under = heads.head_sdf(scalp[None])[0].numpy()
        skin = ~hair & (v[:, 1] > -0.05)
        shell = np.zeros(len(v), bool)
        shell[hair] = shell_mask(v[hair], v[~hair], np.asarray(setup.scalp.centre))
        med = lambda m: round(1000 * float(np.median(true[m])), 2) if np.any(m) else None
        row = {"seed": seed, "face": med(skin & (v[:, 2] > 0.1)), "side": med(skin & (np.abs(v[:, 0]) > 0.12)),
               "shell": med(shell),
               "scalp": round(1000 * float(np.median(under)), 2),
               "scalp_deeper_than_3mm": round(float((under < -0.003).mean()), 3),
               "T_fit": None if fit is None else round(1000 * fit.thickness, 2),
               "T_true": round(1000 * float(heads.params.hair_thickness[0]), 2),
               "stretch": None if fit is None else [round(float(a), 4) for a in fit.axes]}
        rows.append(row)
        print(json.dumps(row), flush=True)
    ok = [r for r in rows if r["face"] is not None and r["shell"] is not None and r["T_fit"] is not None]
    if len(ok) < 2:
        return
    t, face, shell, scalp, fitted = (np.array([r[k] for r in ok], float) for k in ("T_true", "face", "shell", "scalp", "T_fit"))
    thin, thick = t < 16, t > 30
    mean = lambda x, m: f"{x[m].mean():+.2f}" if m.any() else "n/a"
    corr = lambda x: f"{np.corrcoef(x, t)[0, 1]:.2f}"
    print(f"head fit ({len(ok)} seeds, {args.resolution}³), medians per seed against the truth, correlated with the true "
          f"hair thickness: the student's face {corr(face)}, its shell {corr(shell)}, the placed scalp {corr(scalp)}, the "
          f"fitted thickness's error {corr(fitted - t)}. Under thin hair (< 16 mm, {thin.sum()} seeds): face "
          f"{mean(face, thin)} mm, shell {mean(shell, thin)} mm, scalp {mean(scalp, thin)} mm, thickness "
          f"{mean(fitted - t, thin)} mm; under thick hair (> 30 mm, {thick.sum()} seeds): face {mean(face, thick)}, shell "
          f"{mean(shell, thick)}, scalp {mean(scalp, thick)}, thickness {mean(fitted - t, thick)} mm; the scalp more than "
          f"3 mm inside the skull under most of its vertices on {sum(r['scalp_deeper_than_3mm'] > 0.5 for r in ok)} seeds")


if __name__ == "__main__":
    main()
