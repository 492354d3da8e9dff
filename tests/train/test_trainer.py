"""Distillation training: the loss falls on a repeated batch, and resuming is exact."""

import math
from dataclasses import replace
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from panohair.config import TrainConfig
from panohair.errors import InputError
from panohair.teachers.synthetic.teacher import SyntheticTeacher, SyntheticTeacherConfig
from panohair.train.trainer import Trainer

SMALL_TEACHER = SyntheticTeacherConfig(grid_resolution=64, encode_resolution=32, trigrid_resolution=64)


def small(out: Path, **kw) -> TrainConfig:
    base = TrainConfig(out=out, steps=4, student_resolution=16, teacher_resolution=64, coarse_samples=24,
                       fine_samples=16, hidden=32, checkpoint_every=2, log_every=1, lr=5e-4, warmup_steps=0)
    return replace(base, **kw)


def test_a_few_steps_lower_the_loss_on_a_fixed_batch(tmp_path):
    trainer = Trainer(small(tmp_path), teacher=SyntheticTeacher(SMALL_TEACHER))
    losses = [trainer.train_step(batch_step=0)["loss"] for _ in range(8)]
    assert losses[-1] < losses[0], losses
    assert all(torch.isfinite(torch.tensor(losses)))


def test_resume_gives_the_same_losses_as_an_uninterrupted_run(tmp_path):
    straight = Trainer(small(tmp_path / "a"), teacher=SyntheticTeacher(SMALL_TEACHER))
    full = [row["loss"] for row in straight.run()]
    first = Trainer(small(tmp_path / "b", steps=2), teacher=SyntheticTeacher(SMALL_TEACHER))
    first.run()
    resumed = Trainer(small(tmp_path / "b", resume=True), teacher=SyntheticTeacher(SMALL_TEACHER))
    assert resumed.step == 2
    rest = [row["loss"] for row in resumed.run()]
    assert rest[-2:] == full[-2:]  # bitwise: the same floats
    for name, p in straight.model.state_dict().items():
        assert torch.equal(p, resumed.model.state_dict()[name]), name
    assert (tmp_path / "b" / "losses.csv").exists()
    assert (tmp_path / "b" / "loss_curve.png").stat().st_size > 1000
    assert any((tmp_path / "a" / "tensorboard").glob("events.out.tfevents.*"))


def test_resume_refuses_a_different_student(tmp_path):
    Trainer(small(tmp_path, steps=1), teacher=SyntheticTeacher(SMALL_TEACHER)).run()
    # the message says what the checkpoint has, as the option that sets it
    with pytest.raises(InputError, match=r"student configuration differs.*it has --hidden 32 \(this run 16\)"):
        Trainer(small(tmp_path, resume=True, hidden=16), teacher=SyntheticTeacher(SMALL_TEACHER))
    with pytest.raises(InputError, match=r"it has --sdf-experts 0 \(this run 4\)"):
        Trainer(small(tmp_path, resume=True, sdf_experts=4), teacher=SyntheticTeacher(SMALL_TEACHER))


def test_export_student_keeps_the_weights_and_drops_the_optimiser(tmp_path):
    from panohair.eval.evaluate import load_student
    from panohair.io.checkpoints import load_checkpoint
    from panohair.train.trainer import export_student

    trainer = Trainer(small(tmp_path / "run", steps=2), teacher=SyntheticTeacher(SMALL_TEACHER))
    trainer.run()
    path = export_student(tmp_path / "run" / "checkpoint", tmp_path / "student", note="test")
    tensors, meta = load_checkpoint(path)
    assert meta["kind"] == "panohair-student" and meta["step"] == 2
    assert all(k.startswith("student.") for k in tensors)
    model, _ = load_student(path, "cpu")
    for k, v in trainer.model.state_dict().items():
        assert torch.equal(model.state_dict()[k], v)
    with pytest.raises(InputError, match="not a panohair training checkpoint"):
        export_student(path, tmp_path / "again")


def test_init_starts_a_fresh_run_from_an_exported_students_weights(tmp_path):
    from panohair.io.checkpoints import load_checkpoint
    from panohair.train.trainer import export_student

    Trainer(small(tmp_path / "run", steps=2), teacher=SyntheticTeacher(SMALL_TEACHER)).run()
    student = export_student(tmp_path / "run" / "checkpoint", tmp_path / "student")
    source = Trainer(small(tmp_path / "run", steps=2, resume=True), teacher=SyntheticTeacher(SMALL_TEACHER)).model.state_dict()
    tuned = Trainer(small(tmp_path / "tune", init=student, seed=7), teacher=SyntheticTeacher(SMALL_TEACHER))
    assert tuned.step == 0 and tuned.history == []
    for k, v in source.items():
        assert torch.equal(tuned.model.state_dict()[k], v), k  # not the seed-7 initialisation
    tuned.run()
    again = Trainer(small(tmp_path / "tune", init=student, seed=7, resume=True), teacher=SyntheticTeacher(SMALL_TEACHER))
    assert again.step == 4  # --resume wins over --init
    with pytest.raises(InputError, match="student configuration differs"):
        Trainer(small(tmp_path / "other", init=student, hidden=16), teacher=SyntheticTeacher(SMALL_TEACHER))
    # --tangent-orientation changes no weights: a fine-tune may switch it on, a resumed run may not
    tangent = Trainer(small(tmp_path / "tangent", init=student, tangent_orientation=True, attributes_only=True),
                      teacher=SyntheticTeacher(SMALL_TEACHER))
    assert tangent.model.config.tangent_orientation
    row = tangent.train_step(batch_step=0)
    assert row["raw/tangential"] < 1e-6 and row["raw/projection"] > 0  # L_tan is 0 by construction
    tangent.save()
    assert load_checkpoint(tmp_path / "tangent" / "checkpoint")[1]["student"]["tangent_orientation"] is True
    with pytest.raises(InputError, match="--tangent-orientation"):
        Trainer(small(tmp_path / "tangent", resume=True, attributes_only=True), teacher=SyntheticTeacher(SMALL_TEACHER))


def test_warmup_steps_train_the_geometry_alone_and_resume_across_the_boundary(tmp_path):
    """Warm-up steps log only the occupancy term and move only the geometry trunk; a run resumed
    inside the warm-up ends bit-equal to an uninterrupted one that crosses into distillation."""
    trainer = Trainer(small(tmp_path / "w", warmup_steps=50, lr=1e-3), teacher=SyntheticTeacher(SMALL_TEACHER))
    attributes = {k: v.clone() for k, v in trainer.model.mlp_attributes.state_dict().items()}
    rows = [trainer.train_step(batch_step=0) for _ in range(20)]
    assert {k for k in rows[0] if k.startswith("raw/")} == {"raw/occupancy", "raw/eikonal"}
    assert rows[-1]["raw/occupancy"] < 0.95 * rows[0]["raw/occupancy"], [r["raw/occupancy"] for r in rows]
    for k, v in trainer.model.mlp_attributes.state_dict().items():
        assert torch.equal(v, attributes[k]), k
    assert trainer.image_grid() is None

    straight = Trainer(small(tmp_path / "a", warmup_steps=2), teacher=SyntheticTeacher(SMALL_TEACHER))
    full = straight.run()
    assert "raw/projection" in full[-1] and "raw/projection" not in full[0]
    Trainer(small(tmp_path / "b", warmup_steps=2, steps=1), teacher=SyntheticTeacher(SMALL_TEACHER)).run()
    resumed = Trainer(small(tmp_path / "b", warmup_steps=2, resume=True), teacher=SyntheticTeacher(SMALL_TEACHER))
    rest = resumed.run()
    assert [r["loss"] for r in rest[-3:]] == [r["loss"] for r in full[-3:]]


def test_steps_per_latent_rotate_one_latents_views_and_resume_inside_a_block(tmp_path):
    """With steps_per_latent = 3 the three steps of a block share the latent and the teacher's
    views, each rendering a different one first; a run resumed in the middle of a block ends
    bit-equal to an uninterrupted one."""
    cfg = small(tmp_path / "r", steps_per_latent=3, steps=6)
    trainer = Trainer(cfg, teacher=SyntheticTeacher(SMALL_TEACHER))
    from panohair.train.trainer import step_generator

    batches = [trainer._distillation_batch(s, step_generator(0, 0, s)) for s in range(4)]
    z0, cams0, _, tg0 = batches[0]
    for j in (1, 2):
        z, cams, _, tg = batches[j]
        assert torch.equal(z, z0)
        assert torch.equal(cams[0], cams0[j])  # view j is rendered first
        assert torch.equal(tg["image"][0], tg0["image"][j])
        assert sorted(c.sum().item() for c in cams) == sorted(c.sum().item() for c in cams0)
    assert not torch.equal(batches[3][0], z0)  # the next block draws a new latent

    straight = Trainer(small(tmp_path / "a", steps_per_latent=3, steps=5), teacher=SyntheticTeacher(SMALL_TEACHER))
    full = straight.run()
    Trainer(small(tmp_path / "b", steps_per_latent=3, steps=2), teacher=SyntheticTeacher(SMALL_TEACHER)).run()
    resumed = Trainer(small(tmp_path / "b", steps_per_latent=3, steps=5, resume=True), teacher=SyntheticTeacher(SMALL_TEACHER))
    rest = resumed.run()
    assert [r["loss"] for r in rest[-3:]] == [r["loss"] for r in full[-3:]]


def test_a_geometry_phase_after_distillation_by_resuming_with_a_later_warmup(tmp_path):
    """The shipped schedule's geometry phases: a distilled run resumed with --warmup-steps beyond
    its step trains geometry-only steps up to it, then distils again from a fresh Adam state."""
    Trainer(small(tmp_path, steps=2), teacher=SyntheticTeacher(SMALL_TEACHER)).run()
    resumed = Trainer(small(tmp_path, steps=5, warmup_steps=4, resume=True), teacher=SyntheticTeacher(SMALL_TEACHER))
    assert resumed.optimizer.state  # the distillation's moments came back with the checkpoint
    rows = [resumed.train_step() for _ in range(2)]
    assert all({k for k in r if k.startswith("raw/")} == {"raw/occupancy", "raw/eikonal"} for r in rows)
    assert resumed.step == 4
    distilled = resumed.train_step()
    assert "raw/projection" in distilled
    steps = {int(s["step"]) for s in resumed.optimizer.state.values()}
    assert steps == {1}, steps  # the state was cleared at the boundary: one step since


def test_resume_takes_the_learning_rate_of_the_resumed_run(tmp_path):
    Trainer(small(tmp_path, steps=1), teacher=SyntheticTeacher(SMALL_TEACHER)).run()
    resumed = Trainer(small(tmp_path, steps=2, lr=1e-4, resume=True), teacher=SyntheticTeacher(SMALL_TEACHER))
    assert [g["lr"] for g in resumed.optimizer.param_groups] == [1e-4]


class _SphereTeacher:
    """A teacher whose only shape is a sphere of radius 0.2 (density 2 inside, 0 outside)."""

    radius = 0.2

    def density(self, z, points, beta=None):
        return 2.0 * (points.norm(dim=-1) < self.radius).float()

    def surface_density(self, beta=None):
        return 1.0


def test_near_surface_points_lie_on_the_teachers_surface():
    from panohair.train.trainer import near_surface_points, teacher_inside

    teacher = _SphereTeacher()
    g = torch.Generator().manual_seed(0)
    box = (torch.rand(2, 16384, 3, generator=g) * 2 - 1) * 0.5
    box[1] = box[1] * 0.1 + 0.4  # the second latent's points all outside the sphere
    z = torch.zeros(2, 512)
    inside = teacher_inside(teacher, z, box, 0.01)
    assert inside[0].any() and not inside[1].any()
    exact = near_surface_points(teacher, z, box, inside, 500, 0.01, g, sigma=0.0)
    assert exact.shape == (2, 500, 3)
    r = exact[0].norm(dim=-1)
    # Crossing segments of up to ≈ 10 cm, 8 bisections: well within a millimetre of the surface.
    assert (r - teacher.radius).abs().max() < 5e-4, (r - teacher.radius).abs().max()
    assert r.std() < 1e-3 and exact[0].std(0).min() > 0.08  # spread over the sphere, not one spot
    assert torch.equal(exact[1], box[1, :500])  # no crossing: the uniform points are kept
    noisy = near_surface_points(teacher, z, box, inside, 500, 0.01, g)[0].norm(dim=-1) - teacher.radius
    assert 0.003 < noisy.std() < 0.015 and noisy.abs().mean() < 0.01


class _SmoothSphereTeacher(_SphereTeacher):
    """The same sphere with an SDF teacher's density (Eq. 1 of the exact distance), off-centre."""

    centre = torch.tensor([0.05, -0.02, 0.03])

    def density(self, z, points, beta=0.01):
        from panohair.render.sdf2dens import sdf_to_density

        return sdf_to_density((points - self.centre).norm(dim=-1) - self.radius, beta)

    def surface_density(self, beta=0.01):
        return 0.5 / beta


def test_teacher_normals_point_outward_and_flag_flat_density():
    from panohair.train.trainer import teacher_normals

    teacher = _SmoothSphereTeacher()
    g = torch.Generator().manual_seed(2)
    d = F.normalize(torch.randn(1, 400, 3, generator=g), dim=-1)
    r = teacher.radius + (torch.rand(1, 400, 1, generator=g) - 0.5) * 0.03  # within 15 mm of it
    normals, ok = teacher_normals(teacher, torch.zeros(1, 512), teacher.centre + r * d)
    assert ok.all()
    angle = torch.rad2deg(torch.acos((normals * d).sum(-1).clamp(-1, 1)))
    assert angle.max() < 0.5, angle.max()  # the radial direction, outward
    # The step-function sphere has no density gradient off its surface: nothing to align with.
    flat, ok_flat = teacher_normals(_SphereTeacher(), torch.zeros(1, 512), torch.full((1, 5, 3), 0.4))
    assert not ok_flat.any() and torch.equal(flat, torch.zeros_like(flat))


def test_the_normal_term_trains_the_sdf_in_the_warmup_only_when_asked(tmp_path):
    from panohair.train.trainer import warmup_terms

    teacher = SyntheticTeacher(SMALL_TEACHER)
    trainer = Trainer(small(tmp_path / "a", warmup_steps=2, steps=2, near_surface=256, normal=1.0),
                      teacher=teacher)
    z, trigrid = trainer._warmup_latents(0)
    g = torch.Generator().manual_seed(0)
    terms, _ = warmup_terms(trainer.model, teacher, z, trigrid, g, near_surface=256, normal=True)
    assert set(terms) == {"occupancy", "eikonal", "normal"}
    # From the initial sphere the teacher's head normals differ: a positive term ...
    assert 0.0 < terms["normal"].item() < 2.0
    trainer.model.zero_grad()
    terms["normal"].backward()
    sdf_grads = [p.grad for p in trainer.model.sdf_parameters()]
    # ... whose gradient reaches the SDF's readout and nothing that does not shape it.
    assert any(gr is not None and gr.abs().sum() > 0 for gr in sdf_grads)
    assert all(p.grad is None for p in trainer.model.attribute_parameters())
    g = torch.Generator().manual_seed(0)
    plain, _ = warmup_terms(trainer.model, teacher, z, trigrid, g, near_surface=256)
    assert set(plain) == {"occupancy", "eikonal"}
    assert plain["occupancy"].item() == terms["occupancy"].item()  # the same draws either way
    rows = trainer.run()
    assert all("raw/normal" in r and math.isfinite(r["raw/normal"]) for r in rows)


@pytest.mark.parametrize("args", [["--normal", "-1"], ["--normal", "nan"], ["--normal", "1", "--near-surface", "0"],
                                  ["--normal", "1", "--warmup-steps", "0"]])
def test_a_bad_normal_weight_is_a_one_line_error(tmp_path, capsys, args):
    from panohair.cli import main

    assert main(["train", "--out", str(tmp_path), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--normal" in err[0]
    assert not (tmp_path / "checkpoint.json").exists()


def test_the_tangential_weight_scales_l_tan_alone(tmp_path):
    """--tangential-weight W: the logged L_tan term is W × its raw value, the same raw value at any
    W on the same draws (the weight changes the update, not what is measured); --no-tangential
    drops the term whatever the weight."""
    rows = {}
    for w in (10.0, 30.0):
        trainer = Trainer(small(tmp_path / f"w{w}", attributes_only=True, tangential_weight=w),
                          teacher=SyntheticTeacher(SMALL_TEACHER))
        rows[w] = trainer.train_step(batch_step=0)
        assert rows[w]["loss/tangential"] == pytest.approx(w * rows[w]["raw/tangential"], rel=1e-6)
    assert rows[10.0]["raw/tangential"] == rows[30.0]["raw/tangential"] > 0
    off = Trainer(small(tmp_path / "off", attributes_only=True, tangential=False, tangential_weight=30.0),
                  teacher=SyntheticTeacher(SMALL_TEACHER)).train_step(batch_step=0)
    assert "raw/tangential" not in off


@pytest.mark.parametrize("flag", ["--tangential-weight", "--eikonal", "--occupancy"])
@pytest.mark.parametrize("value", ["-1", "nan", "inf"])
def test_a_bad_loss_weight_is_a_one_line_error(tmp_path, capsys, flag, value):
    from panohair.cli import main

    assert main(["train", "--out", str(tmp_path), flag, value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and flag in err[0]
    assert not (tmp_path / "checkpoint.json").exists()


def test_near_surface_occupancy_points_train_and_resume_exactly(tmp_path):
    cfg = dict(warmup_steps=2, steps=4, near_surface=256)
    straight = Trainer(small(tmp_path / "a", **cfg), teacher=SyntheticTeacher(SMALL_TEACHER))
    full = straight.run()
    assert all(torch.isfinite(torch.tensor([r["loss"] for r in full])))
    Trainer(small(tmp_path / "b", **{**cfg, "steps": 1}), teacher=SyntheticTeacher(SMALL_TEACHER)).run()
    rest = Trainer(small(tmp_path / "b", **cfg, resume=True), teacher=SyntheticTeacher(SMALL_TEACHER)).run()
    assert [r["loss"] for r in rest[-3:]] == [r["loss"] for r in full[-3:]]
    plain = Trainer(small(tmp_path / "c", warmup_steps=2, steps=1, near_surface=0),
                    teacher=SyntheticTeacher(SMALL_TEACHER)).run()
    assert plain[0]["loss"] != full[0]["loss"]  # the extra points enter the occupancy term


@pytest.mark.parametrize("count", [-1, 8193])
def test_near_surface_out_of_range_is_a_one_line_error(tmp_path, capsys, count):
    from panohair.cli import main

    assert main(["train", "--out", str(tmp_path), "--near-surface", str(count)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--near-surface" in err[0] and "out of range" in err[0]
    assert not (tmp_path / "checkpoint.json").exists()


def test_a_latent_without_a_crossing_keeps_uniform_points_even_beyond_its_count():
    from panohair.train.trainer import near_surface_points, teacher_inside

    teacher = _SphereTeacher()
    g = torch.Generator().manual_seed(1)
    box = torch.rand(1, 100, 3, generator=g) * 0.05 + 0.4  # all outside, fewer than asked for
    z = torch.zeros(1, 512)
    pts = near_surface_points(teacher, z, box, teacher_inside(teacher, z, box, 0.01), 300, 0.01, g)
    assert pts.shape == (1, 300, 3)
    assert torch.equal(pts[0], box[0, torch.arange(300) % 100])  # the box points, repeated


def test_lr_end_falls_by_a_half_cosine_within_each_phase():
    from panohair.train.trainer import phase_learning_rate

    cfg = TrainConfig(lr=1e-3, lr_end=1e-4, warmup_steps=5, steps=15)
    lrs = [phase_learning_rate(t, cfg) for t in range(15)]
    assert lrs[0] == pytest.approx(1e-3) and lrs[4] == pytest.approx(1e-4)  # the warm-up [0, 5)
    assert lrs[2] == pytest.approx(0.5 * (1e-3 + 1e-4))  # its middle step
    assert lrs[5] == pytest.approx(1e-3) and lrs[14] == pytest.approx(1e-4)  # the distillation [5, 15)
    assert all(a > b for a, b in zip(lrs[:4], lrs[1:5])) and all(a > b for a, b in zip(lrs[5:14], lrs[6:]))
    assert phase_learning_rate(20, cfg) == pytest.approx(1e-4)  # past --steps it stays at the end
    assert {phase_learning_rate(t, replace(cfg, lr_end=None)) for t in range(15)} == {1e-3}


def test_lr_end_is_applied_and_resumes_exactly(tmp_path):
    from panohair.train.trainer import phase_learning_rate

    cfg = dict(warmup_steps=2, steps=4, lr_end=5e-5)
    straight = Trainer(small(tmp_path / "a", **cfg), teacher=SyntheticTeacher(SMALL_TEACHER))
    full = straight.run()
    assert [r["lr"] for r in full] == [phase_learning_rate(t, straight.cfg) for t in range(4)]
    assert full[1]["lr"] == pytest.approx(5e-5) and full[2]["lr"] == pytest.approx(5e-4)
    assert straight.optimizer.param_groups[0]["lr"] == pytest.approx(5e-5)
    Trainer(small(tmp_path / "b", **{**cfg, "steps": 2}), teacher=SyntheticTeacher(SMALL_TEACHER)).run()
    rest = Trainer(small(tmp_path / "b", **cfg, resume=True), teacher=SyntheticTeacher(SMALL_TEACHER)).run()
    assert [r["loss"] for r in rest[-2:]] == [r["loss"] for r in full[2:]]  # bitwise
    constant = Trainer(small(tmp_path / "c", warmup_steps=2, steps=3), teacher=SyntheticTeacher(SMALL_TEACHER)).run()
    assert constant[1]["lr"] == 5e-4 and constant[2]["loss"] != full[2]["loss"]  # step 1's update differs


@pytest.mark.parametrize("flag,value", [("--lr-end", "-1"), ("--lr", "0")])
def test_a_learning_rate_that_is_not_positive_is_a_one_line_error(tmp_path, capsys, flag, value):
    from panohair.cli import main

    assert main(["train", "--out", str(tmp_path), flag, value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and flag in err[0] and "positive" in err[0]
    assert not (tmp_path / "checkpoint.json").exists()


def test_attributes_only_moves_the_label_orientation_and_colour_heads_alone_and_resumes_exactly(tmp_path):
    """--attributes-only: the geometry (trunk, SDF readout, β) stays bit-equal, the label,
    orientation and colour heads learn (their loss falls on a repeated batch), only their terms
    are logged, and a resumed run ends bit-equal to an uninterrupted one."""
    trainer = Trainer(small(tmp_path / "t", attributes_only=True, lr=2e-3), teacher=SyntheticTeacher(SMALL_TEACHER))
    before = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    rows = [trainer.train_step(batch_step=0) for _ in range(10)]
    assert {k for k in rows[0] if k.startswith("raw/")} == {"raw/image", "raw/hair", "raw/tangential", "raw/projection"}
    assert rows[-1]["loss"] < rows[0]["loss"], [r["loss"] for r in rows]
    assert rows[-1]["raw/image"] < rows[0]["raw/image"], [r["raw/image"] for r in rows]
    after = trainer.model.state_dict()
    moved = {k for k in before if not torch.equal(before[k], after[k])}
    assert moved and all(k.startswith(("mlp_attributes.", "head_hair.", "head_orient.", "head_rgb.")) for k in moved), moved
    assert all(any(k.startswith(h) for k in moved) for h in ("head_orient.", "head_hair.", "head_rgb."))

    straight = Trainer(small(tmp_path / "a", attributes_only=True), teacher=SyntheticTeacher(SMALL_TEACHER)).run()
    Trainer(small(tmp_path / "b", attributes_only=True, steps=2), teacher=SyntheticTeacher(SMALL_TEACHER)).run()
    rest = Trainer(small(tmp_path / "b", attributes_only=True, resume=True), teacher=SyntheticTeacher(SMALL_TEACHER)).run()
    assert [r["loss"] for r in rest[-2:]] == [r["loss"] for r in straight[-2:]]
    with pytest.raises(InputError, match="--attributes-only differs"):
        Trainer(small(tmp_path / "b", resume=True), teacher=SyntheticTeacher(SMALL_TEACHER))


def test_attributes_only_with_a_warmup_is_a_one_line_error(tmp_path):
    with pytest.raises(InputError, match="pass --warmup-steps 0"):
        Trainer(small(tmp_path, attributes_only=True, warmup_steps=10), teacher=SyntheticTeacher(SMALL_TEACHER))


def test_sdf_experts_train_resume_and_refuse_a_plain_students_weights(tmp_path):
    # --sdf-experts K: warm-up steps lower the occupancy term with the mixture readout, the
    # checkpoint records K, and a plain student's weights do not load into it.
    from panohair.train.trainer import export_student

    cfg = small(tmp_path / "mix", sdf_experts=3, warmup_steps=50, steps=50, lr=1e-3)
    trainer = Trainer(cfg, teacher=SyntheticTeacher(SMALL_TEACHER))
    rows = [trainer.train_step(batch_step=0) for _ in range(15)]
    assert rows[-1]["raw/occupancy"] < 0.95 * rows[0]["raw/occupancy"], [r["raw/occupancy"] for r in rows]
    trainer.save()
    again = Trainer(replace(cfg, resume=True), teacher=SyntheticTeacher(SMALL_TEACHER))
    assert again.model.config.sdf_experts == 3 and again.step == 15
    for k, v in trainer.model.state_dict().items():
        assert torch.equal(again.model.state_dict()[k], v), k
    Trainer(small(tmp_path / "plain", steps=2), teacher=SyntheticTeacher(SMALL_TEACHER)).run()
    plain = export_student(tmp_path / "plain" / "checkpoint", tmp_path / "plain_student")
    with pytest.raises(InputError, match="--sdf-experts"):
        Trainer(small(tmp_path / "other", init=plain, sdf_experts=3), teacher=SyntheticTeacher(SMALL_TEACHER))
