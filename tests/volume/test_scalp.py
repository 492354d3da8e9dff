import numpy as np
import pytest

from panohair.errors import InputError
from panohair.extract.mesh import is_manifold, is_watertight
from panohair.volume.scalp import (
    TEMPLATE_CENTRE,
    UNIVERSAL_FIT,
    check_fit,
    derive_flame_fit,
    derive_universal_fit,
    flame_scalp,
    procedural_scalp,
)
from volume.test_flame import ch, dump


def test_procedural_scalp_is_a_closed_head_with_a_scalp_cap():
    scalp = procedural_scalp()
    assert is_watertight(scalp.faces) and is_manifold(scalp.faces)
    top = scalp.vertices[:, 1].max()
    centroids = scalp.vertices[scalp.faces].mean(1)
    assert scalp.scalp_faces.sum() > 0.1 * len(scalp.faces)
    # the scalp holds the crown and never the face (eyes and below at the front)
    crown = np.argmax(centroids[:, 1])
    assert scalp.scalp_faces[crown]
    face = (centroids[:, 2] > 0.1) & (centroids[:, 1] < 0.03) & (np.abs(centroids[:, 0]) < 0.05)
    assert face.any() and not scalp.scalp_faces[face].any()
    uv = scalp.uv[scalp.scalp_vertex_mask]
    assert np.isfinite(uv).all() and np.abs(uv).max() <= 1.0 + 1e-6
    sdf = scalp.head_sdf(np.array([TEMPLATE_CENTRE, [0.0, top + 0.05, 0.0], [0.0, 0.0, 0.6]], np.float32))
    assert sdf[0] < -0.1 and sdf[1] > 0.04 and sdf[2] > 0.2


def test_template_ear_holds_every_ear_of_the_family():
    # Under the hair the ear is unseen: the head model's must hold the largest one the family
    # has (or strands pass through the true ear), and be no larger than it.
    import dataclasses

    import torch

    from panohair.teachers.synthetic.fields import SyntheticHeads
    from panohair.teachers.synthetic.params import LATENT_DIM, param_bounds, params_from_latent
    from panohair.volume.scalp import template_ear_size

    median = params_from_latent(torch.zeros(1, LATENT_DIM))
    names = [f.name for f in dataclasses.fields(median)]
    lo, hi = (float(b[names.index("ear_size")]) for b in param_bounds())
    assert template_ear_size() == pytest.approx(hi)
    g = torch.Generator().manual_seed(0)
    # both ears' boxes: |x| 0.15-0.23, y −0.06…0.05, z −0.09…0.01 (the ear's centre is at
    # |x| ≈ 0.18, y −0.005, z −0.04)
    box = torch.rand(20000, 3, generator=g) * torch.tensor([0.08, 0.11, 0.10]) + torch.tensor([0.15, -0.06, -0.09])
    box[::2, 0] *= -1
    ours = procedural_scalp().head_sdf(box.numpy())
    for size in (lo, 0.5 * (lo + hi), hi):
        heads = SyntheticHeads(dataclasses.replace(median, ear_size=torch.full_like(median.ear_size, size)))
        with torch.no_grad():
            true = heads.head_sdf(box[None])[0].numpy()
        # the model holds this ear: inside it wherever the true head is (to the universal fit's
        # shift of the template, 0.9 mm down)
        assert ours[true < 0].max() < 1.5e-3
        near = np.abs(true) < 0.01
        gap = np.abs(ours - true)[near]
        if size == hi:
            assert np.quantile(gap, 0.99) < 1.5e-3  # the largest ear: the same surface
        else:
            assert np.quantile(gap, 0.99) > 3e-3  # a smaller one lies well inside it


def test_universal_fit_is_what_the_derivation_gives():
    # The recorded constants came from seeds 0-199; a subset must land close to them.
    s, t, rms = derive_universal_fit(range(12), per_head=400)
    s_f, t_f = UNIVERSAL_FIT
    assert abs(s - s_f) / s_f < 0.02
    assert np.abs(np.subtract(t, t_f)).max() < 0.004
    assert rms < 0.012


def test_check_fit_rejects_malformed_fits():
    assert check_fit((0.2, (0, 0.05, 0))) == (0.2, (0.0, 0.05, 0.0))
    for bad in [(0.0, (0, 0, 0)), (-1, (0, 0, 0)), (0.2, (0, 0)), "x", (0.2, (0, np.nan, 0))]:
        with pytest.raises(InputError):
            check_fit(bad)


def _fake_flame(tmp_path, scale=0.7, shift=(0.01, -0.3, 0.02)):
    """A FLAME-structured file whose template is the procedural head in other units, open at the
    neck (as FLAME is), written with chumpy-class arrays."""
    head = procedural_scalp()
    s_f, t_f = UNIVERSAL_FIT
    v = (head.vertices - np.asarray(t_f)) / s_f * scale + np.asarray(shift)  # "FLAME units"
    keep = head.vertices[head.faces].mean(1)[:, 1] > -0.2  # cut the neck off: an open mesh
    used = np.unique(head.faces[keep])
    remap = -np.ones(len(v), np.int64)
    remap[used] = np.arange(len(used))
    faces = remap[head.faces[keep]].astype(np.uint32)
    data = {"v_template": ch(v[used].astype(np.float64)), "f": faces, "bs_style": "lbs"}
    return dump(data, tmp_path / "generic_model.pkl"), v[used], head.scalp_vertex_mask[used]


def test_flame_universal_fit_recovers_the_placement(tmp_path):
    _, v, _ = _fake_flame(tmp_path)
    s, t, rms = derive_flame_fit(v)
    s_f, t_f = UNIVERSAL_FIT
    # x_world = s · v + t must undo v = (x − t_f)/s_f · 0.7 + shift
    assert abs(s - s_f / 0.7) / (s_f / 0.7) < 0.01
    expected_t = np.asarray(t_f) - s_f / 0.7 * np.array([0.01, -0.3, 0.02])
    assert np.abs(np.subtract(t, expected_t)).max() < 0.003
    assert rms < 0.002


def test_flame_scalp_solid_and_regions(tmp_path):
    path, _, scalp_mask = _fake_flame(tmp_path)
    scalp = flame_scalp(path)
    assert is_watertight(scalp.faces)  # the neck opening was capped
    reference = procedural_scalp()
    rng = np.random.default_rng(0)
    pts = (rng.random((4000, 3)) - 0.5) * np.array([0.5, 0.5, 0.5]) + np.array([0, 0.05, 0])
    ref = reference.head_sdf(pts.astype(np.float32))
    got = scalp.head_sdf(pts.astype(np.float32))
    sure = (np.abs(ref) > 0.012) & (pts[:, 1] > -0.15)  # away from the surface and the cut neck
    assert (np.sign(ref[sure]) == np.sign(got[sure])).mean() > 0.995
    assert scalp.scalp_faces.sum() > 0.1 * len(scalp.faces)

    masks = {"scalp": np.nonzero(scalp_mask)[0].astype(np.int64), "face": np.array([0, 1, 2])}
    masks_path = dump(masks, tmp_path / "FLAME_masks.pkl")
    by_masks = flame_scalp(path, masks_path)
    agree = (by_masks.scalp_faces == scalp.scalp_faces).mean()
    assert agree > 0.9
    dump({"face": np.array([0])}, tmp_path / "bad_masks.pkl")
    with pytest.raises(InputError, match="no 'scalp' region"):
        flame_scalp(path, tmp_path / "bad_masks.pkl")


def test_flame_scalp_errors(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        flame_scalp(tmp_path / "missing.pkl")
    (tmp_path / "junk.pkl").write_bytes(b"not a pickle at all")
    with pytest.raises(InputError):
        flame_scalp(tmp_path / "junk.pkl")
