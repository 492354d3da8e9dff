import numpy as np
import pytest

from panohair.errors import InputError
from panohair.teachers.registry import make_teacher, seed_latent
from panohair.teachers.synthetic.params import latent_from_seed


def test_registry_names_and_errors():
    assert make_teacher("synthetic").name == "synthetic"
    with pytest.raises(InputError, match="unknown teacher 'stylegan'"):
        make_teacher("stylegan")
    with pytest.raises(InputError, match="needs --teacher-checkpoint"):
        make_teacher("panohead")
    with pytest.raises(InputError, match="for --teacher panohead"):
        make_teacher("synthetic", checkpoint="x.pkl")


def test_seed_latents_follow_each_teachers_convention():
    synthetic = make_teacher("synthetic")
    assert np.array_equal(seed_latent(synthetic, 7).numpy(), latent_from_seed(7).numpy())

    class FakePanoHead:
        name = "panohead"

    z = seed_latent(FakePanoHead(), 7)
    assert np.allclose(z.numpy(), np.random.RandomState(7).randn(1, 512).astype(np.float32))
