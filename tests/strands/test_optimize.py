"""strands/optimize.py: its Adam (the loss and chunking tests sit with the growth, tests/strands/test_grow.py)."""

import torch

from panohair.strands.optimize import FunctionalAdam


def test_functional_adam_matches_torch_adam_to_the_bit():
    """FunctionalAdam is torch.optim.Adam's CPU arithmetic without the class (and its dynamo
    import): the same parameters after several steps, a tensor without a gradient skipped."""
    g = torch.Generator().manual_seed(0)
    init = [torch.randn(7, 3, generator=g), torch.randn(4, generator=g), torch.randn(2, 2, generator=g)]
    ours = [t.clone().requires_grad_(True) for t in init]
    ref = [t.clone().requires_grad_(True) for t in init]
    opt_ours, opt_ref = FunctionalAdam(ours, lr=0.01), torch.optim.Adam(ref, lr=0.01)
    for step in range(6):
        for params, opt in ((ours, opt_ours), (ref, opt_ref)):
            opt.zero_grad()
            loss = (params[0] ** 3).sum() + params[1].sin().sum()
            if step % 2 == 0:  # the third tensor gets a gradient every other step only
                loss = loss + (params[2] * params[2]).sum()
            loss.backward()
            opt.step()
    for a, b in zip(ours, ref):
        assert torch.equal(a, b)
    assert not torch.equal(ours[0], init[0])
