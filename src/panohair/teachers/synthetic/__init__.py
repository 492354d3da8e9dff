"""Synthetic teacher: a procedural, differentiable, generative head-and-hair model with exact truth.

``latent_from_seed`` → ``params_from_latent`` → :class:`SyntheticHeads` (SDFs, hair labels, scalp,
orientation field, albedo) → ``sample_scalp_roots`` / ``trace_strands`` (true strands).
"""

from panohair.teachers.synthetic.fields import (
    SyntheticHeads,
    ellipsoid_sdf,
    round_max,
    round_min,
    smax,
    smin,
)
from panohair.teachers.synthetic.params import (
    FAMILIES,
    LATENT_DIM,
    NUM_PARAMS,
    PARAM_NAMES,
    PARAM_RANGES,
    PARAM_SPECS,
    StyleParams,
    family_of,
    family_shares,
    latent_from_seed,
    params_from_latent,
    params_from_seed,
    projection_matrix,
)
from panohair.teachers.synthetic.strands import sample_scalp_roots, trace_strands

__all__ = [
    "FAMILIES", "LATENT_DIM", "NUM_PARAMS", "PARAM_NAMES", "PARAM_RANGES", "PARAM_SPECS",
    "StyleParams", "SyntheticHeads", "ellipsoid_sdf", "family_of", "family_shares",
    "latent_from_seed", "params_from_latent", "params_from_seed", "projection_matrix",
    "round_max", "round_min", "sample_scalp_roots", "smax", "smin", "trace_strands",
]
