"""The synthetic teacher behind the Teacher protocol: renders, masks, densities, tri-grids, truth."""

import json

import numpy as np
import pytest
import torch

from panohair.cli import main
from panohair.extract.mesh import is_watertight, signed_volume
from panohair.geometry.cameras import camera_vector, frontal_camera, orbit_poses, yaw_pitch_pose
from panohair.geometry.projection import orientation_error
from panohair.io.meshes import read_ply
from panohair.student.trigrid import sample_trigrid
from panohair.supervision.gabor import CONFIDENCE_THRESHOLD
from panohair.teachers.base import Teacher
from panohair.teachers.synthetic.params import latent_from_seed
from panohair.teachers.synthetic.teacher import SyntheticTeacher, SyntheticTeacherConfig


@pytest.fixture(scope="module")
def teacher():
    return SyntheticTeacher(SyntheticTeacherConfig(grid_resolution=96, encode_resolution=64, trigrid_resolution=64))


def test_is_a_teacher(teacher):
    assert isinstance(teacher, Teacher)


def test_same_seed_gives_bitwise_the_same_render_and_trigrid(teacher):
    z = latent_from_seed([7])
    a = SyntheticTeacher(teacher.config).render(z, frontal_camera(), 64)
    b = SyntheticTeacher(teacher.config).render(z, frontal_camera(), 64)
    assert torch.equal(a.image, b.image) and torch.equal(a.hair_mask, b.hair_mask)
    assert torch.equal(a.gabor.theta, b.gabor.theta)
    assert torch.equal(teacher.trigrid(z), SyntheticTeacher(teacher.config).trigrid(z))
    other = teacher.render(latent_from_seed([8]), frontal_camera(), 64)
    assert not torch.equal(a.image, other.image)


def test_masks_agree_with_the_fields(teacher):
    z = latent_from_seed([11])
    cams = orbit_poses(2, pitch=-0.2)
    r = teacher.render(z.expand(2, -1), cams, 96, gabor=False)
    heads = teacher.heads(z)
    hit = r.extras["hit"]
    pts = r.extras["surface_points"]
    for i in range(2):
        p = pts[i][hit[i]][None]
        # Surface points lie on the exact surface and carry the field's label.
        assert heads.sdf(p).abs().max() < 2e-3
        label = heads.hair_label(p)[0]
        mask = r.hair_mask[i, 0].reshape(-1)[hit[i]]
        assert ((mask > 0.5).float() == label).float().mean() > 0.99
    total = r.hair_mask + r.face_mask + r.background
    torch.testing.assert_close(total, torch.ones_like(total))
    # Background where rays miss, hair and face where they hit.
    assert (r.background.reshape(2, -1)[~hit] > 0.99).all()


def test_gabor_follows_the_true_orientation_on_a_fixed_seed(teacher):
    z = latent_from_seed([3])
    r = teacher.render(z, frontal_camera(), 512)
    hair = r.hair_mask[0, 0] > 0.5
    sel = hair & (r.gabor.confidence[0] > CONFIDENCE_THRESHOLD) & (r.extras["theta_weight"][0] > 0.2)
    err = torch.rad2deg(orientation_error(r.gabor.theta[0][sel], r.extras["theta_true"][0][sel]))
    assert sel.sum() > 0.4 * hair.sum()
    assert err.median() < 3.0, err.median()


def test_density_is_eq1_of_the_exact_sdf(teacher):
    z = latent_from_seed([2])
    pts = torch.tensor([[[0.0, 0.05, 0.0], [0.0, 0.05, 0.45]]])  # inside the cranium, outside
    d = teacher.density(z, pts)
    beta = teacher.config.beta
    assert d[0, 0] == pytest.approx(1 / beta, rel=1e-3)
    assert d[0, 1] < 1e-3


def test_gradients_reach_z_through_the_render(teacher):
    z = latent_from_seed([5]).requires_grad_(True)
    c = camera_vector(yaw_pitch_pose(torch.tensor([0.6]), torch.tensor([-0.1])))
    r = teacher.render(z, c, 48, gabor=False)
    (r.image.mean() + r.hair_mask.mean()).backward()
    assert torch.isfinite(z.grad).all() and z.grad.abs().sum() > 0


def test_trigrid_layout_and_exact_channels(teacher):
    z = latent_from_seed([4])
    tg = teacher.trigrid(z)
    res = teacher.config.trigrid_resolution
    assert tg.shape == (1, 3, 32, 3, res, res)
    # Position channels: exact for |x|, |z| ≤ 1/3 and every y in the box (to within a texel of its
    # border), also |y| > 1/3, where a channel on y's depth axis folds back; sampled and averaged
    # they give position / 3.
    pts = (torch.rand(1, 500, 3, generator=torch.Generator().manual_seed(0)) - 0.5) * torch.tensor([0.66, 0.98, 0.66])
    f = sample_trigrid(tg, pts)
    torch.testing.assert_close(3 * f[0, :, 24:27], pts[0], atol=1e-5, rtol=0)
    # Appearance channels: the head's melanin, red and skin tone (averaged over the planes) at
    # every point of the same box, the bottom of long hair (|y| > 1/3) included.
    p = teacher.heads(z).params
    want = torch.stack([p.melanin, p.red, p.skin_tone], -1)[0].expand(pts.shape[1], 3)
    torch.testing.assert_close(f[0, :, 27:30], want, atol=1e-5, rtol=0)
    assert (pts[0, :, 1].abs() > 1 / 3).sum() > 100
    # Each plane's distance channel d = n_w (w - w_hit) vanishes at its own hit: the decoded
    # minimum over the six candidates is close to the exact SDF on the surface.
    r = teacher.render(z, frontal_camera(), 64, gabor=False)
    p = r.extras["surface_points"][r.extras["hit"]][None]
    f = 3 * sample_trigrid(tg, p)[0]
    d = f[:, [0, 4, 8, 12, 16, 20]]
    assert d.abs().min(-1).values.median() < 0.01


def test_texel_line_march_is_the_trilinear_grid_lookup(teacher):
    # The tri-grid's lines are marched by separable interpolation of the SDF grid; it must give
    # the scattered trilinear lookup's values at the same points, on both sides of every plane.
    z = latent_from_seed([4, 9])
    grid = teacher.sdf_grid(z)
    e = 24
    centres = (torch.arange(e, dtype=torch.float32) + 0.5) / e - 0.5
    vv, uu = torch.meshgrid(centres, centres, indexing="ij")
    t = teacher._march_depths(0.0, 1.5, torch.device("cpu"))
    for axes in ((0, 1, 2), (0, 2, 1), (1, 2, 0)):
        au, av, aw = axes
        lines = teacher._axis_line_samples(grid, axes, centres, 0.0, 1.5)
        for side, sign in enumerate((1.0, -1.0)):
            pts = torch.zeros(2, e * e, len(t), 3)
            pts[..., au] = uu.reshape(-1, 1)
            pts[..., av] = vv.reshape(-1, 1)
            pts[..., aw] = -sign * 0.75 + t * sign
            want = teacher._grid_lookup(grid, pts.reshape(2, -1, 3)).reshape(2, e * e, len(t))
            torch.testing.assert_close(lines[side], want, atol=2e-6, rtol=0)
            assert (want < 0).any() and (want > 0).any()  # the lines do cross the head


def test_teacher_render_command_writes_images_and_watertight_truth(tmp_path):
    rc = main(["teacher", "render", "--seed", "1", "--views", "2", "--resolution", "64",
               "--truth-resolution", "64", "--out", str(tmp_path)])
    assert rc == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert len(report["views"]) == 2 and report["family"]
    for name in ("view0_image.png", "view1_orientation_gabor.png", "orientation_legend.png", "contact_sheet.png"):
        assert (tmp_path / name).stat().st_size > 0
    for mesh in ("head.ply", "hair_volume.ply"):
        v, f, props = read_ply(tmp_path / "truth" / mesh)
        assert is_watertight(f) and signed_volume(v, f) > 0
    fields = np.load(tmp_path / "truth" / "fields.npz")
    o = fields["orientation"]
    np.testing.assert_allclose(np.linalg.norm(o, axis=-1), 1.0, atol=1e-4)
    # Orientation is tangent: |o · n| small on the hair surface.
    assert np.median(np.abs((o * fields["normals"]).sum(-1))) < 0.05


def test_teacher_render_rejects_bad_input(tmp_path, capsys):
    assert main(["teacher", "render", "--resolution", "10", "--out", str(tmp_path)]) == 2
    assert "resolution 10 is out of range" in capsys.readouterr().err
    assert main(["teacher", "render", "--seed", "-3", "--out", str(tmp_path)]) == 2
