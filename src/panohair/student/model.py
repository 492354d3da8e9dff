"""The student Ψ: SDF, colour, hair label and 3D hair orientation over tri-grid features.

Architecture (two decoders of PanoHead's OSGDecoder shape, reference/panohead.md §7, widened):

    f   = sample_trigrid(T, x)                        (N, M, C)   mean of the three planes
    h_g = MLP_geometry(f)  [Linear → Softplus] × ``layers``        (N, M, H)
    h_a = MLP_attributes(f)                                         (N, M, H)
    s = |x − c0| − r0 + head_sdf(h_g)                 (N, M)      signed distance, negative inside
        (or, with ``sdf_experts`` K > 0, + Σ_k softmax(gate(h_g))_k · readout_k([f, |x − c0| − r0]))
    c = sigmoid(head_rgb(h_g))                        (N, M, 3)   colour in [0, 1]
    ℓ = head_hair(h_a)                                (N, M)      hair logit (p = sigmoid(ℓ))
    o = normalise(head_orient(h_a))                   (N, M, 3)   unit 3D hair orientation
        (with ``tangent_orientation``: o − (o·n̂)n̂, normalised, n̂ = ∇s/|∇s| held fixed)

Why two trunks: with one shared trunk, the label and orientation losses (weights 10, read at
surface points that are held fixed) dominate its gradients — measured on a training step, the
trunk's gradient from the image loss was 100× smaller than from L_hair or L_proj — so the geometry
starved. The geometry trunk now learns from the density, image and eikonal terms only, the
attribute trunk from the hair, tangential and projection terms; rendering runs the geometry trunk
alone.

Geometric initialisation. The SDF is a sphere (centre c0, radius r0) plus a learned residual whose
last (and only) layer starts at zero weight and bias, so at initialisation s(x) is *exactly*
|x − c0| − r0 for any tri-grid. The sphere term is not in the network, so it stays in force where
the features vanish (beyond the [-0.5, 0.5]³ feature box the tri-grid reads zeros, the MLP outputs
a constant and the residual is constant): extraction on [-0.75, 0.75]³ sees a sphere-like SDF
there instead of spurious surfaces, and |∇s| = 1 away from the box.

The SDF readout. PanoHead's shape reads the SDF off the trunk by one Linear (``sdf_experts`` = 0,
the default and every shipped student so far). ``sdf_experts`` = K > 0 reads it instead as a
mixture of K linear readouts of the features themselves (and of the sphere term, so a readout can
cancel it), weighted by a softmax gate over the trunk: the trunk then only has to say *which*
readout governs a point, and the readouts carry the distance at the features' own precision. Why:
the synthetic teacher's features place the surface about three times more closely than the
shipped student decodes it (``benchmarks/surface_error.py --feature-rule``), because a small
smooth MLP learns slowly to *select* among feature channels. Measured from scratch with the
warm-up terms alone (docs/known_limits.md): the mixture's surface is closer after the same steps.
The readouts start at zero, so the SDF still starts exactly as the sphere.

The tangent plane (``tangent_orientation``; off by default, as in the paper's model). The paper
asks the orientations to lie in the surface's tangent plane through L_tan, a loss of weight
λ4 = 10; the separate attribute trunk does not see the SDF's gradient, and it stays out of the plane
(the shipped sixteenth: L_tan 0.119, while the TRUE orientations against its normals give 0.083;
λ4 = 30 moved it by 0.004). With the flag the head's vector is projected onto the tangent plane of
the student's own SDF — the limit λ4 → ∞, exact — so L_tan is 0 by construction and the loss term
has no gradient; the normal is detached, so the orientation losses still cannot move the
geometry. Measured (docs/known_limits.md): on curly hair, where the Gabor targets are sparse and
the head wanders out of the plane, Angle3D falls by up to 5°; on straight hair, already within
5–10°, the student's normal error (about 10° on hair) costs up to 1°. Callers that hold the
normal already pass it (``normal=``: the trainer's and the eval's ∇s, an extracted mesh's vertex
normals); otherwise ∇s is computed by autograd.

Orientation semantics are sign-free: o and −o are the same line (DESIGN.md). The raw 3-vector is
normalised (with a tiny floor so that a zero vector gives a finite result); every loss that uses o
is invariant to its sign.

Density (paper Eq. 1, applied to −s; see :mod:`panohair.render.sdf2dens`) uses a learnable β in
``self.sdf2dens``. Checkpoints store ``config_dict()`` (plain JSON types) next to the state dict.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from panohair.render.sdf2dens import SDF2Dens
from panohair.student.trigrid import sample_trigrid

__all__ = ["Student", "StudentConfig", "StudentOutput"]


@dataclass
class StudentConfig:
    """Hyper-parameters of :class:`Student` (all plain types, JSON-serialisable).

    feature_dim: tri-grid channels C (PanoHead: 32). hidden: MLP width. layers: number of hidden
    layers (each Linear + Softplus; ≥ 1). sdf_experts: 0 for the SDF read off the trunk by one
    Linear (PanoHead's shape), K > 0 for a gated mixture of K linear readouts of the features
    (module docstring). sphere_centre, sphere_radius: the initial sphere of the
    SDF (world units; a head-sized sphere slightly above and behind the origin). beta_init,
    beta_min: the SDF → density β (:class:`panohair.render.sdf2dens.SDF2Dens`). box_warp: the
    tri-grid's world extent (PanoHead: 1, features in [-0.5, 0.5]³). feature_scale: a constant
    factor on the sampled features before the MLP, for a teacher whose features are far from unit
    scale (the synthetic teacher's are distances of ~0.1 averaged over three planes: at ×1 a
    softplus MLP sees them in its linear range and learns the surface slowly; measured on 16
    latents, 600 occupancy-only steps reach occupancy IoU 0.70–0.81 on unseen latents at ×1 and
    0.92 at ×10). PanoHead: 1.
    """

    feature_dim: int = 32
    hidden: int = 128
    layers: int = 2
    sphere_centre: tuple[float, float, float] = (0.0, 0.05, -0.02)
    sphere_radius: float = 0.24
    beta_init: float = 0.01
    beta_min: float = 1e-4
    box_warp: float = 1.0
    feature_scale: float = 1.0
    sdf_experts: int = 0
    tangent_orientation: bool = False

    def __post_init__(self) -> None:
        self.sphere_centre = tuple(float(v) for v in self.sphere_centre)
        if len(self.sphere_centre) != 3:
            raise ValueError(f"sphere_centre needs 3 values, got {self.sphere_centre}")
        if self.feature_dim < 1 or self.hidden < 1 or self.layers < 1:
            raise ValueError(
                f"feature_dim, hidden and layers must be positive, got "
                f"{self.feature_dim}, {self.hidden}, {self.layers}"
            )
        if not self.sphere_radius > 0:
            raise ValueError(f"sphere_radius must be positive, got {self.sphere_radius}")
        if self.sdf_experts < 0:
            raise ValueError(f"sdf_experts must be 0 or positive, got {self.sdf_experts}")
        if not self.feature_scale > 0:
            raise ValueError(f"feature_scale must be positive, got {self.feature_scale}")
        if not self.box_warp > 0:
            raise ValueError(f"box_warp must be positive, got {self.box_warp}")

    def to_dict(self) -> dict[str, Any]:
        """Plain-type dict (tuples become lists) for JSON."""
        d = asdict(self)
        d["sphere_centre"] = list(self.sphere_centre)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> StudentConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError (a checkpoint from another
        model must not load silently)."""
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown StudentConfig keys: {sorted(unknown)}")
        kw = dict(d)
        if "sphere_centre" in kw:
            kw["sphere_centre"] = tuple(kw["sphere_centre"])
        return cls(**kw)


@dataclass
class StudentOutput:
    """Student outputs at points (N, M, 3).

    sdf: (N, M), negative inside. rgb: (N, M, 3) in [0, 1] (sigmoid). hair_logit: (N, M) (hair
    probability = sigmoid). orientation: (N, M, 3) unit vectors, sign-free (o ≡ −o).
    """

    sdf: Tensor
    rgb: Tensor
    hair_logit: Tensor
    orientation: Tensor

    @property
    def hair_prob(self) -> Tensor:
        """Hair probability (N, M) = sigmoid(hair_logit)."""
        return torch.sigmoid(self.hair_logit)


class Student(nn.Module):
    """The PanoHair student Ψ(x | T) (see the module docstring for the architecture).

    Args:
        config: :class:`StudentConfig` (defaults when None).

    Parameters: ``mlp`` (the geometry trunk), ``mlp_attributes`` (the label and orientation
    trunk), ``head_sdf`` (or ``sdf_gate`` and ``sdf_readouts``), ``head_rgb``, ``head_hair``,
    ``head_orient`` (one Linear each) and
    ``sdf2dens.rho`` (learnable β). The sphere centre is a non-persistent buffer (it lives in the
    config, not the state dict).
    """

    def __init__(self, config: StudentConfig | None = None):
        super().__init__()
        self.config = config if config is not None else StudentConfig()
        cfg = self.config
        def trunk() -> nn.Sequential:
            layers: list[nn.Module] = []
            width = cfg.feature_dim
            for _ in range(cfg.layers):
                layers += [nn.Linear(width, cfg.hidden), nn.Softplus()]
                width = cfg.hidden
            return nn.Sequential(*layers)

        self.mlp = trunk()
        self.mlp_attributes = trunk()
        if cfg.sdf_experts == 0:
            self.head_sdf = nn.Linear(cfg.hidden, 1)
        else:
            self.sdf_gate = nn.Linear(cfg.hidden, cfg.sdf_experts)
            self.sdf_readouts = nn.Linear(cfg.feature_dim + 1, cfg.sdf_experts)
        self.head_rgb = nn.Linear(cfg.hidden, 3)
        self.head_hair = nn.Linear(cfg.hidden, 1)
        self.head_orient = nn.Linear(cfg.hidden, 3)
        self.zero_sdf_residual()
        self.register_buffer(
            "sphere_centre", torch.tensor(cfg.sphere_centre, dtype=torch.float32), persistent=False
        )
        self.sdf2dens = SDF2Dens(cfg.beta_init, cfg.beta_min)

    # ----------------------------------------------------------------------------------------
    # Evaluation
    # ----------------------------------------------------------------------------------------

    def _check(self, trigrid: Tensor, points: Tensor) -> None:
        if trigrid.ndim != 6 or trigrid.shape[1] != 3 or trigrid.shape[2] != self.config.feature_dim:
            raise ValueError(
                f"trigrid must be (N, 3, C={self.config.feature_dim}, D, H, W), got {tuple(trigrid.shape)}"
            )
        if points.ndim != 3 or points.shape[-1] != 3 or points.shape[0] != trigrid.shape[0]:
            raise ValueError(
                f"points must be (N={trigrid.shape[0]}, M, 3), got {tuple(points.shape)}"
            )

    def _features(self, trigrid: Tensor, points: Tensor) -> Tensor:
        """Tri-grid features f (N, M, C) at points (N, M, 3)."""
        self._check(trigrid, points)
        f = sample_trigrid(trigrid, points, self.config.box_warp)
        return f if self.config.feature_scale == 1.0 else f * self.config.feature_scale

    def _sphere(self, points: Tensor) -> Tensor:
        """|x − c0| − r0: (N, M)."""
        c0 = self.sphere_centre.to(dtype=points.dtype, device=points.device)
        return torch.linalg.vector_norm(points - c0, dim=-1) - self.config.sphere_radius

    def _attributes(self, f: Tensor) -> tuple[Tensor, Tensor]:
        """Hair logit (N, M) and unit orientation (N, M, 3) from features f (N, M, C)."""
        a = self.mlp_attributes(f)
        return self.head_hair(a)[..., 0], F.normalize(self.head_orient(a), dim=-1, eps=1e-12)

    def zero_sdf_residual(self) -> None:
        """The geometric initialisation: the layer that carries the SDF's residual (``head_sdf``,
        or the mixture's ``sdf_readouts``) set to zero, so that s is the sphere exactly."""
        layer = self.head_sdf if self.config.sdf_experts == 0 else self.sdf_readouts
        nn.init.zeros_(layer.weight)
        nn.init.zeros_(layer.bias)

    def _sdf_readout(self, f: Tensor, h: Tensor, points: Tensor) -> Tensor:
        """s (N, M) from features f (N, M, C), the geometry trunk's h (N, M, H) and the points."""
        sphere = self._sphere(points)
        if self.config.sdf_experts == 0:
            return sphere + self.head_sdf(h)[..., 0]
        readouts = self.sdf_readouts(torch.cat([f, sphere[..., None]], dim=-1))  # (N, M, K)
        return sphere + (torch.softmax(self.sdf_gate(h), dim=-1) * readouts).sum(-1)

    def sdf_parameters(self) -> list[nn.Parameter]:
        """The geometry trunk's and the SDF readout's parameters (not colour, not β)."""
        heads = [self.head_sdf] if self.config.sdf_experts == 0 else [self.sdf_gate, self.sdf_readouts]
        return [p for m in (self.mlp, *heads) for p in m.parameters()]

    def _in_tangent_plane(self, orientation: Tensor, trigrid: Tensor, points: Tensor,
                          normal: Tensor | None) -> Tensor:
        """The orientations (N, M, 3), projected onto the tangent plane when the config says so
        (module docstring): normal (N, M, 3), any length, or None for ∇s by autograd; held fixed."""
        if not self.config.tangent_orientation:
            return orientation
        if normal is None:
            _, normal = self.sdf_and_normal(trigrid, points)
        if normal.shape != orientation.shape:
            raise ValueError(f"normal must be {tuple(orientation.shape)}, got {tuple(normal.shape)}")
        n = F.normalize(normal.detach().to(orientation), dim=-1, eps=1e-12)
        return F.normalize(orientation - (orientation * n).sum(-1, keepdim=True) * n, dim=-1, eps=1e-12)

    def forward(self, trigrid: Tensor, points: Tensor) -> StudentOutput:
        """All outputs at world points.

        trigrid: (N, 3, C, D, H, W) teacher features; points: (N, M, 3) world coordinates.
        Returns :class:`StudentOutput` (sdf (N, M), rgb (N, M, 3), hair_logit (N, M),
        orientation (N, M, 3) unit). Differentiable w.r.t. the tri-grid, the points and the
        parameters (the orientation's tangent plane, when used, is held fixed).
        """
        f = self._features(trigrid, points)
        h = self.mlp(f)
        hair_logit, orientation = self._attributes(f)
        return StudentOutput(
            sdf=self._sdf_readout(f, h, points),
            rgb=torch.sigmoid(self.head_rgb(h)),
            hair_logit=hair_logit,
            orientation=self._in_tangent_plane(orientation, trigrid, points, None),
        )

    def sdf(self, trigrid: Tensor, points: Tensor) -> Tensor:
        """Signed distance (N, M) at points (N, M, 3) (only the geometry trunk and the SDF head run)."""
        f = self._features(trigrid, points)
        return self._sdf_readout(f, self.mlp(f), points)

    def hair_and_orientation(self, trigrid: Tensor, points: Tensor,
                             normal: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Hair probability (N, M) and unit orientation (N, M, 3) at points (N, M, 3): only the
        attribute trunk runs (what the labels on an extracted mesh need), and with
        ``tangent_orientation`` the geometry too unless ``normal`` (N, M, 3) is given."""
        logit, orientation = self._attributes(self._features(trigrid, points))
        return torch.sigmoid(logit), self._in_tangent_plane(orientation, trigrid, points, normal)

    def sdf_and_rgb(self, trigrid: Tensor, points: Tensor) -> tuple[Tensor, Tensor]:
        """SDF (N, M) and colour (N, M, 3): the geometry trunk only (what rendering needs)."""
        f = self._features(trigrid, points)
        h = self.mlp(f)
        return self._sdf_readout(f, h, points), torch.sigmoid(self.head_rgb(h))

    def sdf_and_normal(
        self, trigrid: Tensor, points: Tensor, create_graph: bool = False
    ) -> tuple[Tensor, Tensor]:
        """SDF (N, M) and its spatial gradient ∇s (N, M, 3) at points (N, M, 3), by autograd.

        ∇s is the outward normal direction (unnormalised; |∇s| ≈ 1 for a true SDF).
        create_graph=True keeps the gradient differentiable (for the eikonal and tangential
        losses, which must train the SDF through the normal). With create_graph=False the
        gradient is detached, and the call works inside ``torch.no_grad()`` too (gradient mode is
        enabled locally). The returned SDF carries the caller's autograd state: attached when the
        caller has gradients enabled, detached under ``no_grad``.
        """
        outer = torch.is_grad_enabled()
        with torch.enable_grad():
            x = points if points.requires_grad else points.detach().requires_grad_(True)
            s = self.sdf(trigrid, x)
            (grad,) = torch.autograd.grad(
                s.sum(), x, create_graph=create_graph, retain_graph=create_graph or outer
            )
        if not outer:
            s, grad = s.detach(), grad.detach()
        return s, grad

    def attribute_parameters(self) -> list[nn.Parameter]:
        """The parameters of the label and orientation trunk and heads."""
        return [*self.mlp_attributes.parameters(), *self.head_hair.parameters(), *self.head_orient.parameters()]

    def appearance_parameters(self) -> list[nn.Parameter]:
        """What reads a fixed geometry (``--attributes-only``): the label and orientation trunk and
        heads, and the colour head (which reads the geometry trunk but does not shape the SDF)."""
        return [*self.attribute_parameters(), *self.head_rgb.parameters()]

    def density(self, sdf: Tensor) -> Tensor:
        """Density σ (...) of SDF values (...) with the learnable β (paper Eq. 1 applied to −s)."""
        return self.sdf2dens(sdf)

    @property
    def beta(self) -> Tensor:
        """Current β (0-dim tensor)."""
        return self.sdf2dens.beta

    def field(self, trigrid: Tensor) -> Callable[[Tensor], tuple[Tensor, dict[str, Tensor]]]:
        """A field for :func:`panohair.render.volume.render_rays` (use ``activation=self.sdf2dens``).

        trigrid: (N, 3, C, D, H, W). The closure maps points (N, M, 3) to (raw, values) with raw the
        SDF (N, M) and values {"rgb": (N, M, 3)}, so the rendered value is the colour image (labels
        and orientations are read at surface points, not composited).
        """

        def _field(points: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
            sdf, rgb = self.sdf_and_rgb(trigrid, points)
            return sdf, {"rgb": rgb}

        return _field

    # ----------------------------------------------------------------------------------------
    # Configuration
    # ----------------------------------------------------------------------------------------

    def config_dict(self) -> dict[str, Any]:
        """The configuration as plain JSON types (store next to the state dict)."""
        return self.config.to_dict()

    @classmethod
    def from_config_dict(cls, d: Mapping[str, Any]) -> Student:
        """A freshly initialised student from :meth:`config_dict`'s output (load weights after)."""
        return cls(StudentConfig.from_dict(d))

    def extra_repr(self) -> str:
        c = self.config
        return (
            f"feature_dim={c.feature_dim}, hidden={c.hidden}, layers={c.layers}, "
            f"sphere=({', '.join(f'{v:g}' for v in c.sphere_centre)}; r={c.sphere_radius:g})"
        )
