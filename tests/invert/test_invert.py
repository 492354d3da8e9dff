"""`panohair invert` end to end (a synthetic render as the photo, tiny budgets) and PTI's parts."""

import json

import pytest
import torch
from _students import all_hair_student
from PIL import Image

from panohair.cli import main
from panohair.geometry.cameras import frontal_camera
from panohair.invert.pti import InversionSettings, invert, ssim
from panohair.io.checkpoints import load_checkpoint
from panohair.io.images import save_png
from panohair.teachers.registry import seed_latent
from panohair.teachers.synthetic.teacher import SyntheticTeacher, SyntheticTeacherConfig

SMALL = SyntheticTeacherConfig(grid_resolution=64, encode_resolution=32, trigrid_resolution=64)


def test_ssim_is_one_for_equal_images_and_falls_with_noise():
    a = torch.rand(1, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    assert abs(float(ssim(a, a)) - 1) < 1e-6
    noisy = (a + 0.2 * torch.randn(a.shape, generator=torch.Generator().manual_seed(1))).clamp(0, 1)
    assert float(ssim(a, noisy)) < 0.9
    with pytest.raises(ValueError):
        ssim(a, a[:, :2])


def test_soft_render_equals_render_where_rays_hit_and_has_silhouette_gradients():
    teacher = SyntheticTeacher(SMALL)
    cam = frontal_camera(1)
    z = seed_latent(teacher, 3).requires_grad_(True)
    hard = teacher.render(z, cam, 48, gabor=False)
    soft = teacher.render_soft(z, cam, 48)
    hit = hard.extras["hit"].reshape(1, 1, 48, 48).expand(-1, 3, -1, -1)
    assert torch.equal(soft[hit], hard.image[hit])
    # Missed rays near the silhouette carry a gradient in z; in render() they are constant.
    miss_sum = soft[~hit].sum()
    (grad,) = torch.autograd.grad(miss_sum, z)
    assert float(grad.abs().sum()) > 0


def test_inversion_lowers_the_loss_and_tuning_changes_only_the_offset():
    teacher = SyntheticTeacher(SMALL)
    cam = frontal_camera(1)
    with torch.no_grad():
        photo = teacher.render(seed_latent(teacher, 5), cam, 48, gabor=False).image
    res = invert(teacher, photo, cam, InversionSettings(starts=3, search_resolution=32, resolution=48,
                                                         latent_steps=6, tune_steps=3))
    lat = res.history["latent/total"]
    assert lat[-1] < lat[0] and len(res.history["tune/total"]) == 3
    assert res.z.shape == (1, 512) and teacher.param_offset is not None
    assert res.tuned["param_offset"].abs().sum() > 0
    # The teacher's cached grids know the offset: rendering the pivot again gives the tuned head.
    with torch.no_grad():
        again = teacher.render_soft(res.z, cam, 48)
    torch.testing.assert_close(again, res.reconstruction)


@pytest.mark.slow
def test_invert_writes_everything(tmp_path, monkeypatch):
    monkeypatch.setenv("PANOHAIR_PROGRESS", "0")
    teacher = SyntheticTeacher()
    with torch.no_grad():
        photo = teacher.render(seed_latent(teacher, 1003), frontal_camera(1), 96, gabor=False).image
    save_png(tmp_path / "photo.png", photo[0])
    ckpt = all_hair_student(tmp_path / "student")
    out = tmp_path / "inv"
    assert main(["invert", "--image", str(tmp_path / "photo.png"), "--out", str(out), "--checkpoint", str(ckpt),
                 "--starts", "2", "--latent-steps", "3", "--tune-steps", "2", "--invert-resolution", "48",
                 "--resolution", "64", "--strands", "100", "--points", "16", "--preview-resolution", "64"]) == 0
    for name in ("input.png", "reconstruction.png", "novel_views.png", "hair_mask.png", "orientation.png",
                 "loss_curves.png", "head.ply", "hair_volume.ply", "strands.usdc", "strands.hair", "report.json"):
        assert (out / name).stat().st_size > 0, name
    tensors, meta = load_checkpoint(out / "latent")
    assert tensors["z"].shape == (1, 512) and meta["camera_source"] == "frontal (default)"
    tuned, tmeta = load_checkpoint(out / "generator_tuned")
    assert tmeta["kind"] == "panohair-tuned-generator" and tuned["param_offset"].shape == (25,)
    report = json.loads((out / "report.json").read_text())
    assert report["inversion"]["reconstruction_psnr"] > 10 and report["strands"]["count"] == 100
    assert Image.open(out / "novel_views.png").size == (4 * 64 + 5 * 4, 64 + 2 * 4)


@pytest.mark.parametrize("make, fragment", [
    (lambda p: p.write_text("not a picture"), "is not an image"),
    (lambda p: Image.new("L", (128, 128), 100).save(p), "colour"),
    (lambda p: Image.new("RGB", (40, 40)).save(p), "too small"),
])
def test_invert_bad_photo_is_one_line_and_writes_nothing(make, fragment, tmp_path, capsys):
    photo = tmp_path / "photo.png"
    make(photo)
    code = main(["invert", "--image", str(photo), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and fragment in err[0], err
    assert not (tmp_path / "out").exists()


def test_invert_needs_an_image_and_a_good_camera(tmp_path, capsys):
    assert main(["invert", "--out", str(tmp_path / "o")]) == 2
    assert "--image PHOTO is required" in capsys.readouterr().err
    Image.new("RGB", (128, 128), (200, 120, 90)).save(tmp_path / "p.png")
    (tmp_path / "cam.json").write_text(json.dumps([1.0] * 16))
    assert main(["invert", "--image", str(tmp_path / "p.png"), "--camera", str(tmp_path / "cam.json"),
                 "--out", str(tmp_path / "o")]) == 2
    assert "expected 25 numbers" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_panohead_inversion_optimises_w_plus_then_the_weights_and_pins_the_pivot():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "teachers" / "panohead"))
    from _panohead_helpers import small_generator

    from panohair.teachers.panohead.teacher import PanoHeadTeacher

    teacher = PanoHeadTeacher(small_generator(seed=1))
    cam = frontal_camera(1)
    with torch.no_grad():
        photo = ((teacher.images(torch.randn(1, 512, generator=torch.Generator().manual_seed(7)), cam)["image"] + 1) / 2).clamp(0, 1)
    before = {k: v.clone() for k, v in teacher.generator.state_dict().items()}
    res = invert(teacher, photo, cam, InversionSettings(starts=2, search_resolution=32, resolution=32,
                                                         latent_steps=3, tune_steps=2))
    assert len(res.history["latent/total"]) == 3 and len(res.history["tune/total"]) == 2
    ws = res.latent["ws"]
    with torch.no_grad():  # stage 1 moved W+ away from the start's mapping
        mapped = teacher.generator.mapping(res.start_z, cam, teacher.config.truncation_psi,
                                           teacher.config.truncation_cutoff)
    assert ws.shape == mapped.shape and not torch.equal(ws, mapped)
    changed = [k for k, v in teacher.generator.state_dict().items() if not torch.equal(v, before[k])]
    assert changed and all(not p.requires_grad for p in teacher.generator.parameters())
    # The pivot z now names the optimised W+ on the tuned generator.
    torch.testing.assert_close(teacher.ws(res.z), ws)
    with torch.no_grad():
        expected = teacher.generator.trigrid(ws, teacher.config.noise_mode, teacher._rng())
    torch.testing.assert_close(teacher.trigrid(res.z), expected)
    assert set(res.tuned) == set(before)
