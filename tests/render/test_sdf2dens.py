import math

import pytest
import torch

from panohair.render.sdf2dens import SDF2Dens, sdf_to_density


def test_value_limits_and_zero():
    beta = 0.01
    s = torch.tensor([-1.0, -0.2, 0.0, 0.2, 1.0])
    sigma = sdf_to_density(s, beta)
    assert sigma[0] == pytest.approx(1 / beta, rel=1e-6)  # deep inside → 1/β
    assert sigma[4] == pytest.approx(0.0, abs=1e-20)  # far outside → 0
    assert sigma[2] == pytest.approx(1 / (2 * beta), rel=1e-6)  # surface → 1/(2β)
    # Exact Laplace-CDF form applied to −s
    assert sigma[1] == pytest.approx((1 - 0.5 * math.exp(-20)) / beta, rel=1e-6)
    assert sigma[3] == pytest.approx(0.5 * math.exp(-20) / beta, rel=1e-5)
    # Monotone: decreasing in s (negative inside is dense).
    grid = torch.linspace(-0.1, 0.1, 1001)
    assert (sdf_to_density(grid, beta).diff() <= 0).all()


def test_matches_paper_eq1_applied_to_minus_s():
    beta = 0.05
    s = torch.linspace(-0.5, 0.5, 101, dtype=torch.float64)
    x = -s  # the paper's argument
    paper = torch.where(x <= 0, torch.exp(x / beta) / (2 * beta), (1 - 0.5 * torch.exp(-x / beta)) / beta)
    torch.testing.assert_close(sdf_to_density(s, beta), paper)


def test_stability_huge_ratio():
    s = torch.tensor([1e4, -1e4, 0.0, 1e-3, -1e-3], requires_grad=True)
    beta = torch.tensor(1e-4, requires_grad=True)
    sigma = sdf_to_density(s, beta)
    v = sigma.detach()
    assert torch.isfinite(v).all()
    assert 0.0 <= v[0] < 1e-30
    assert float(v[1]) == pytest.approx(1e4, rel=1e-6)
    assert float(v[2]) == pytest.approx(5e3, rel=1e-6)
    (sigma * torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0])).sum().backward()
    assert torch.isfinite(s.grad).all() and torch.isfinite(beta.grad).all()
    # dσ/ds at 0 is −1/(2β²) on both sides (σ is C¹ there).
    assert float(s.grad[2]) == pytest.approx(3 * -1 / (2 * 1e-4**2), rel=1e-5)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_stability_float_types_and_tiny_beta(dtype):
    s = torch.tensor([1e30, -1e30, 1e4, -1e4], dtype=dtype, requires_grad=True)
    beta = torch.tensor(1e-6, dtype=dtype, requires_grad=True)
    sigma = sdf_to_density(s, beta)
    sigma.sum().backward()
    assert torch.isfinite(sigma).all() and torch.isfinite(s.grad).all() and torch.isfinite(beta.grad).all()


def test_gradcheck_sdf_and_beta():
    # Values around the surface and with |s|/β up to 60 on both sides.
    s = torch.tensor([-0.6, -0.05, -0.004, 0.0, 0.003, 0.05, 0.6], dtype=torch.float64, requires_grad=True)
    beta = torch.tensor(0.01, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(sdf_to_density, (s, beta), eps=1e-7, atol=1e-6, rtol=1e-4)
    # Per-element β (broadcast), large ratios
    b2 = torch.full((7,), 0.02, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(sdf_to_density, (s, b2), eps=1e-7, atol=1e-6, rtol=1e-4)


def test_module_parameterisation():
    m = SDF2Dens(beta_init=0.01, beta_min=1e-4)
    assert float(m.beta.detach()) == pytest.approx(0.01, rel=1e-5)
    assert [n for n, _ in m.named_parameters()] == ["rho"]
    s = torch.tensor([-0.01, 0.0, 0.02])
    torch.testing.assert_close(m(s), sdf_to_density(s, m.beta.detach()))
    m(s).sum().backward()
    assert m.rho.grad is not None and torch.isfinite(m.rho.grad)
    # β stays above β_min however negative ρ gets, and the gradient is relative for small β.
    with torch.no_grad():
        m.rho.fill_(-200.0)
    assert m.beta >= torch.tensor(1e-4) and float(m.beta.detach()) == pytest.approx(1e-4)
    fixed = SDF2Dens(beta_init=0.003, learnable=False)
    assert list(fixed.parameters()) == [] and float(fixed.beta.detach()) == pytest.approx(0.003, rel=1e-5)
    assert "rho" in fixed.state_dict()
    with pytest.raises(ValueError):
        SDF2Dens(beta_init=1e-5, beta_min=1e-4)


def test_module_float64_gradcheck():
    m = SDF2Dens(beta_init=0.02).double()
    s = torch.linspace(-0.3, 0.3, 9, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x, r: sdf_to_density(x, m.beta_min + torch.nn.functional.softplus(r)),
                                    (s, m.rho.detach().clone().requires_grad_()), eps=1e-7, atol=1e-6, rtol=1e-4)
