"""`panohair extract` end to end on a small grid with a random-weight student checkpoint."""

import json

import numpy as np
import pytest
from _students import all_hair_student

from panohair.cli import main
from panohair.extract.mesh import is_manifold, is_watertight
from panohair.io.meshes import read_ply


@pytest.fixture(scope="module")
def student_checkpoint(tmp_path_factory):
    return all_hair_student(tmp_path_factory.mktemp("ckpt") / "student")


def test_extract_writes_head_hair_surface_and_closed_volume(tmp_path, student_checkpoint, monkeypatch):
    monkeypatch.setenv("PANOHAIR_PROGRESS", "0")
    out = tmp_path / "ex"
    assert main(["extract", "--seed", "3", "--resolution", "96", "--checkpoint", str(student_checkpoint),
                 "--out", str(out)]) == 0
    _, f, props = read_ply(out / "head.ply")
    assert len(f) > 0 and {"hair", "orientation_0", "orientation_1", "orientation_2"} <= set(props)
    orient = np.stack([props[f"orientation_{k}"] for k in range(3)], 1)
    assert np.allclose(np.linalg.norm(orient, axis=1), 1.0, atol=1e-4)
    _, _, hprops = read_ply(out / "hair_surface.ply")
    assert "orientation_0" in hprops
    vv, vf, _ = read_ply(out / "hair_volume.ply")
    report = json.loads((out / "report.json").read_text())
    assert report["hair_volume"]["faces"] == len(vf)
    assert 0.75 <= report["scalp"]["shrink_under_hair"] <= 1.0
    assert report["scalp"]["stretch"] == [1.0, 1.0, 1.0]  # every vertex hair: no skin to fit to, the universal fit stays
    assert len(vf) and is_watertight(vf) and is_manifold(vf, len(vv))
    for stage in ("trigrid", "sdf_grid", "marching_cubes", "vertex_attributes", "hair_surface", "scalp_fit",
                  "hair_volume"):
        assert stage in report["timings_seconds"]
    assert not list(out.glob("*.tmp*"))  # nothing half-written left behind


@pytest.mark.parametrize("args, fragment", [
    (["--resolution", "16"], "resolution 16 is out of range"),
    (["--depth", "-1"], "--depth"),
    (["--flame", "/nonexistent/generic_model.pkl"], "does not exist"),
    (["--flame-masks", "/nonexistent/m.pkl"], "--flame-masks needs --flame"),
    (["--lift-views", "65"], "--lift-views 65 is out of range [0, 64]"),
    (["--head-fit", "flame"], "invalid choice 'flame' for argument '--head-fit'. Expected one of ('shell', 'teacher', 'universal')"),
])
def test_extract_bad_input_is_one_line(args, fragment, tmp_path, student_checkpoint, capsys):
    code = main(["extract", "--checkpoint", str(student_checkpoint), "--out", str(tmp_path / "x"), *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and fragment in err[0], err


def test_the_teacher_surface_is_positive_inside_and_crosses_where_the_teacher_does():
    import torch

    from panohair.extract.pipeline import teacher_surface
    from panohair.teachers.registry import make_teacher, seed_latent

    teacher = make_teacher("synthetic")
    z = seed_latent(teacher, 3)
    p = np.random.default_rng(0).uniform(-0.3, 0.3, (4000, 3)).astype(np.float32)
    inside = teacher_surface(teacher, z)(p)
    with torch.no_grad():
        sdf = teacher.heads(z).sdf(torch.from_numpy(p)[None])[0].numpy()
    far = np.abs(sdf) > 1e-3  # the density's float32 level test is exact only away from the surface
    assert inside.shape == (4000,) and far.sum() > 3000
    assert np.array_equal(inside[far] > 0, sdf[far] < 0)


def test_an_sdf_surface_is_minus_the_sdf():
    import torch

    from panohair.extract.pipeline import sdf_surface

    p = np.random.default_rng(1).uniform(-0.5, 0.5, (100, 3)).astype(np.float32)
    got = sdf_surface(lambda q: torch.linalg.vector_norm(q, dim=-1) - 0.3)(p)
    np.testing.assert_allclose(got, 0.3 - np.linalg.norm(p, axis=1), atol=1e-6)


def test_lift_views_replace_the_hair_surface_orientations_where_seen(tmp_path, student_checkpoint, monkeypatch):
    """--lift-views: the seen hair vertices get the lifted orientations, on the hair surface and on
    the head mesh alike; the unseen ones keep the student's; the report says how many were seen."""
    import dataclasses

    from panohair.config import HeadOptions
    from panohair.extract.pipeline import extract_seed, setup_extraction, write_extraction

    setup = dataclasses.replace(setup_extraction(HeadOptions(resolution=64, checkpoint=str(student_checkpoint),
                                                             lift_views=2)), lift_resolution=128)
    lifted, timings = extract_seed(setup, 3)
    plain, _ = extract_seed(dataclasses.replace(setup, lift_views=0), 3)
    assert np.array_equal(lifted.hair.vertices, plain.hair.vertices)
    changed = np.abs(lifted.hair.orientation - plain.hair.orientation).max(1) > 1e-5
    seen = lifted.head.stats["lift_seen"]
    assert 0 < seen < 1 and changed.mean() == pytest.approx(seen, abs=2 / len(changed))
    assert np.allclose(np.linalg.norm(lifted.hair.orientation, axis=1), 1.0, atol=1e-4)
    idx = lifted.hair.vertex_index
    assert np.array_equal(lifted.head.orientation[idx], lifted.hair.orientation)
    rest = np.setdiff1d(np.arange(len(plain.head.vertices)), idx)
    assert np.array_equal(lifted.head.orientation[rest], plain.head.orientation[rest])
    assert "orientation_lift" in timings and "lift_seen" not in plain.head.stats
    counts = write_extraction(lifted, tmp_path / "ex")
    assert counts["hair_surface"]["lifted_share"] == pytest.approx(seen, abs=1e-4)
    assert "lifted_share" not in write_extraction(plain, tmp_path / "plain")["hair_surface"]


def test_extraction_from_head_rebuilds_what_the_labels_decide(student_checkpoint):
    """The stages after the head mesh, run again: the same labels give the same hair surface and
    volume; relabelling the upper half of the hair as skin shrinks both to the rest."""
    import dataclasses

    from panohair.config import HeadOptions
    from panohair.extract.pipeline import extract_seed, extraction_from_head, setup_extraction

    setup = setup_extraction(HeadOptions(resolution=64, checkpoint=str(student_checkpoint), head_fit="shell"))
    ex, _ = extract_seed(setup, 3)
    again = extraction_from_head(ex.head, setup.scalp, depth=setup.depth, head_fit="shell")
    assert np.array_equal(again.hair.vertices, ex.hair.vertices)
    assert np.array_equal(again.volume.field, ex.volume.field)
    assert {"hair_surface", "scalp_fit", "hair_volume"} <= set(again.timings)
    upper = ex.head.vertices[:, 1] > np.median(ex.head.vertices[:, 1])
    labels = np.where(upper, 0.0, ex.head.hair).astype(np.float32)
    cut = extraction_from_head(dataclasses.replace(ex.head, hair=labels), setup.scalp, depth=setup.depth,
                               head_fit="shell")
    assert 0 < len(cut.hair.vertices) < len(ex.hair.vertices)
    # the hair surface keeps the faces that touch a hair vertex: at most one voxel above the cut
    assert cut.hair.vertices[:, 1].max() <= np.median(ex.head.vertices[:, 1]) + 1.01 * ex.head.spec.spacing
    assert ex.hair.vertices[:, 1].max() > np.median(ex.head.vertices[:, 1]) + 2 * ex.head.spec.spacing
    assert 0 < cut.volume.occupancy().sum() < ex.volume.occupancy().sum()
