"""The PanoHead teacher on a converted random-weight checkpoint (reduced channels)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from _panohead_helpers import (
    official_checkpoint,
    small_generator,
    small_init_kwargs,
    write_official_pickle,
)

from panohair.errors import InputError
from panohair.geometry.cameras import camera_vector, frontal_camera, yaw_pitch_pose
from panohair.student.trigrid import sampling_layout
from panohair.supervision.masks import HairSegmenter
from panohair.teachers.base import Teacher, TeacherRender
from panohair.teachers.panohead.convert import convert_checkpoint
from panohair.teachers.panohead.teacher import PanoHeadTeacher, PanoHeadTeacherConfig


class TopHalf:
    """A stand-in segmenter: 'hair' is the upper half of the image, where it is bright-ish."""

    def __init__(self):
        self.calls = []

    def __call__(self, images):
        self.calls.append(tuple(images.shape))
        n, _, h, w = images.shape
        m = torch.zeros(n, 1, h, w)
        m[:, :, : h // 2] = 1.0
        return m


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("teacher")
    g = small_generator(7)
    pkl = write_official_pickle(tmp / "ph.pkl", official_checkpoint(
        g, small_init_kwargs(), tmp / "M", with_training_state=False))
    return convert_checkpoint(pkl, tmp / "ph"), g


@pytest.fixture(scope="module")
def teacher(checkpoint):
    return PanoHeadTeacher(checkpoint[0], segmenter=TopHalf())


def _z(n, seed=0):
    return torch.randn(n, 512, generator=torch.Generator().manual_seed(seed))


def test_protocol_and_attributes(teacher):
    assert isinstance(teacher, Teacher)
    assert isinstance(TopHalf(), HairSegmenter)
    assert teacher.name == "panohead" and teacher.z_dim == 512 and teacher.background == 0.0
    assert teacher.meta["format"] == "panohair-panohead"


def test_trigrid_is_the_generators_at_frontal_conditioning(teacher, checkpoint):
    _, g = checkpoint
    z = _z(2)
    tg = teacher.trigrid(z)
    assert tg.shape == (2, 3, 32, 3, 64, 64)
    with torch.no_grad():
        ws = g.mapping(z[:1], frontal_camera(1), 0.7, 14)
        assert torch.equal(tg[:1], g.trigrid(ws, "const"))
    assert torch.equal(teacher.trigrid(z), tg)  # cached and deterministic
    # handed out channels-innermost (student/trigrid.sampling_layout), converted once when cached
    one = teacher.trigrid(z[:1])
    assert sampling_layout(tg) is tg and sampling_layout(one) is one
    assert teacher.trigrid(z[:1]).data_ptr() == one.data_ptr()


def test_density_is_softplus_of_raw_sigma_without_crop(teacher):
    z = _z(2, 1)
    pts = torch.rand(2, 300, 3, generator=torch.Generator().manual_seed(2)) * 1.5 - 0.75
    d = teacher.density(z, pts, beta=1e-3)
    q = teacher.query(z, pts)
    assert d.shape == (2, 300) and bool((d > 0).all())
    assert torch.equal(d, F.softplus(q["sigma"] - 1))
    assert q["features"].shape == (2, 300, 32)
    # far outside the tri-grid every feature is zero, so σ is the decoder's constant
    far = teacher.query(z, torch.full((2, 4, 3), 0.95))["sigma"]
    assert torch.allclose(far, far[:, :1].expand_as(far))


def test_render_masks_gabor_and_determinism(teacher):
    z = _z(1, 3).repeat(2, 1)  # two views of one latent: the backbone runs once
    cams = camera_vector(yaw_pitch_pose(torch.tensor([0.0, 1.0]), torch.tensor([-0.2, 0.0])))
    r = teacher.render(z, cams, resolution=64)
    assert isinstance(r, TeacherRender)
    assert r.image.shape == (2, 3, 64, 64) and float(r.image.min()) >= 0 and float(r.image.max()) <= 1
    for m in (r.hair_mask, r.face_mask, r.background):
        assert m.shape == (2, 1, 64, 64) and float(m.min()) >= 0 and float(m.max()) <= 1 + 1e-6
    assert torch.allclose(r.hair_mask + r.face_mask + r.background, torch.ones(2, 1, 64, 64), atol=1e-6)
    assert float(r.hair_mask[:, :, 40:].max()) == 0.0  # the segmenter's mask, within the head
    assert teacher.segmenter.calls[-1] == (2, 3, 512, 512)  # segmented at the SR resolution
    assert r.gabor is not None and r.gabor.theta.shape == (2, 64, 64)
    assert r.extras["depth"].shape == (2, 1, 64, 64) and r.extras["hit"].shape == (2, 64 * 64)
    assert not torch.equal(r.image[0], r.image[1])  # two different cameras
    again = teacher.render(z, cams, resolution=64, gabor=False)
    assert torch.equal(again.image, r.image) and again.gabor is None
    full = teacher.render(z[:1], cams[:1], resolution=512, gabor=False)
    assert full.image.shape == (1, 3, 512, 512)


def test_camera_offset_option(checkpoint):
    st, _ = checkpoint
    plain = PanoHeadTeacher(st, segmenter=TopHalf())
    moved = PanoHeadTeacher(st, PanoHeadTeacherConfig(camera_offset=True), segmenter=TopHalf())
    z, c = _z(1, 4), frontal_camera(1)
    a, b = plain.images(z, c), moved.images(z, c)
    assert "delta_c" in b and b["delta_c"].shape == (1, 3)
    assert not torch.equal(a["image_raw"], b["image_raw"])
    # the render says which cameras it was made from, so projections onto it (the lift) use those
    r = moved.render(z, c, resolution=64, gabor=False)
    assert torch.equal(r.extras["cameras"], moved.generator.offset_cameras(c, b["delta_c"]))
    assert not torch.equal(r.extras["cameras"], c)
    assert "cameras" not in plain.render(z, c, resolution=64, gabor=False).extras


def test_orientation_lift_runs_on_panohead(teacher):
    """The lift reads PanoHead's Gabor map, mask and (volume-rendered) depth map: shapes, unit
    vectors, and the points no view sees keep the student's orientation."""
    from panohair.extract.orientation_lift import lift_from_teacher

    g = torch.Generator().manual_seed(3)
    pts = torch.rand(50, 3, generator=g) * 0.4 - 0.2
    nrm = F.normalize(torch.randn(50, 3, generator=g), dim=-1)
    o = F.normalize(torch.linalg.cross(nrm, torch.randn(50, 3, generator=g), dim=-1), dim=-1)
    lifted, weight = lift_from_teacher(teacher, _z(1), pts, nrm, o, views=3, resolution=64, batch=2)
    assert lifted.shape == (50, 3) and weight.shape == (50,)
    assert torch.allclose(lifted.norm(dim=-1), torch.ones(50), atol=1e-5)
    assert torch.allclose(lifted[weight == 0], o[weight == 0], atol=1e-6)


def test_render_without_segmenter_and_bad_inputs(checkpoint):
    _, g = checkpoint
    t = PanoHeadTeacher(g)  # a generator object works too
    with pytest.raises(InputError, match="hair segmenter"):
        t.render(_z(1), frontal_camera(1), 64)
    with pytest.raises(ValueError):
        t.images(_z(2), frontal_camera(1))
    with pytest.raises(ValueError):
        t.trigrid(torch.zeros(1, 7))
    with pytest.raises(InputError, match="noise mode"):
        PanoHeadTeacher(g, PanoHeadTeacherConfig(noise_mode="bogus"))
    with pytest.raises(InputError, match="returned masks of shape"):
        PanoHeadTeacher(g, segmenter=lambda im: torch.zeros(1, 1, 8, 8)).render(_z(1), frontal_camera(1), 32)
