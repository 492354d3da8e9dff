"""Growing a student's SDF mixture keeps its function."""

import pytest
import torch

from panohair.errors import InputError
from panohair.student.model import Student, StudentConfig
from panohair.student.widen import duplicate_sdf_experts


def _mixture(k: int = 3) -> Student:
    torch.manual_seed(0)
    model = Student(StudentConfig(hidden=16, sdf_experts=k))
    with torch.no_grad():  # readouts start at zero; give them something to carry
        for p in (model.sdf_readouts.weight, model.sdf_readouts.bias, model.sdf_gate.weight):
            p.normal_(0, 0.3)
    return model


def _inputs():
    g = torch.Generator().manual_seed(1)
    return torch.randn(1, 3, 32, 8, 8, 8, generator=g), torch.rand(1, 500, 3, generator=g) - 0.5


def test_duplicated_experts_compute_the_same_sdf():
    model = _mixture()
    trigrid, points = _inputs()
    grown = duplicate_sdf_experts(model, noise=0.0)
    assert grown.config.sdf_experts == 6
    with torch.no_grad():
        torch.testing.assert_close(grown.sdf(trigrid, points), model.sdf(trigrid, points), atol=1e-6, rtol=1e-5)
        a, b = grown.hair_and_orientation(trigrid, points), model.hair_and_orientation(trigrid, points)
    assert all(torch.equal(x, y) for x, y in zip(a, b))


def test_noise_parts_the_copies_and_moves_the_sdf_by_little():
    model = _mixture()
    trigrid, points = _inputs()
    grown = duplicate_sdf_experts(model, noise=1e-4)
    w = grown.sdf_readouts.weight
    assert not torch.equal(w[:3], w[3:])
    assert torch.equal(w[:3], model.sdf_readouts.weight)
    with torch.no_grad():
        change = (grown.sdf(trigrid, points) - model.sdf(trigrid, points)).abs().max()
    assert 0 < change < 1e-2


def test_a_student_without_a_mixture_is_refused():
    with pytest.raises(InputError, match="no SDF mixture"):
        duplicate_sdf_experts(Student(StudentConfig(hidden=16)))
    with pytest.raises(InputError, match="noise"):
        duplicate_sdf_experts(_mixture(), noise=float("nan"))
