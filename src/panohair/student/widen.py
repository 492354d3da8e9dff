"""Growing the SDF mixture of a trained student: K experts → 2K, the same function.

A K-expert mixture (``StudentConfig.sdf_experts``, :mod:`panohair.student.model`) is
s = sphere + Σ_k softmax(gate(h))_k · readout_k(f). Each expert is duplicated: the gate's row and
bias copied, so each copy takes exactly half the original's softmax weight and the pair the whole,
and its readout copied. The copies then get identical gradients and would stay equal, so the
second copy's readout (weights and bias) is perturbed by ``noise``, so that training can pull the
copies apart; the function moves by about ``noise`` · Σ|f| (``benchmarks/widen_mixture.py``
prints the change: 1.4 · 10⁻⁴ of SDF at most on a box of seed 1000 for the tenth's 10⁻⁵, whose
|∇s| ≈ 6 makes that 0.02 mm). Why: the eighth's K = 8 geometry stopped
improving (3000 more warm-up steps left the hair volume where it was), while the same 3000 steps
on the duplicated 16 lowered it (docs/known_limits.md); growing keeps the 9000 steps already spent.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from panohair.errors import InputError
from panohair.student.model import Student

__all__ = ["duplicate_sdf_experts"]


@torch.no_grad()
def duplicate_sdf_experts(model: Student, noise: float = 1e-5, seed: int = 0) -> Student:
    """A new student with ``2K`` SDF experts computing ``model``'s SDF (to within the noise),
    every other parameter copied. model: a Student with ``sdf_experts`` K > 0; noise ≥ 0: the
    standard deviation added to the copies' readouts (0: an exact copy); seed: its generator's."""
    k = model.config.sdf_experts
    if k <= 0:
        raise InputError("the student has no SDF mixture to grow (sdf_experts 0: the SDF is read off by one Linear)")
    if not (noise >= 0 and noise < float("inf")):
        raise InputError(f"the duplicates' noise must be a finite number ≥ 0, got {noise!r}")
    grown = Student(replace(model.config, sdf_experts=2 * k)).to(next(model.parameters()).device)
    state = {name: value.clone() for name, value in model.state_dict().items()}
    g = torch.Generator().manual_seed(seed)
    for name in ("sdf_gate.weight", "sdf_gate.bias", "sdf_readouts.weight", "sdf_readouts.bias"):
        copy = state[name].clone()
        if name.startswith("sdf_readouts") and noise > 0:
            copy += noise * torch.randn(copy.shape, generator=g).to(copy)
        state[name] = torch.cat([state[name], copy], 0)
    grown.load_state_dict(state)
    return grown.train(model.training)
