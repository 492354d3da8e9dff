"""The synthetic teacher behind the Teacher protocol: renders, masks, densities and tri-grids.

Rendering (I⁺). The exact SDF is volume rendered through paper Eq. 1 (on −s, see render/sdf2dens)
with β = 5e-4 and Eq. 3. Samples go where the density is: a cached SDF grid (trilinear, 128³ over
[-0.56, 0.56]³) brackets the first surface crossing of every ray, secant steps on the exact SDF
place it, and twelve samples spaced β apart in SDF units (β/|cos| along the ray) carry the
compositing. Colour is the exact albedo at the crossing, lit by two fixed world lights (so colour
is a function of position that a student can learn), held constant across the band of a few β
where the weights live.
Masks are the composited hair label; the true 2D orientation is the exact 3D orientation at the
crossing, projected with Plücker coordinates. Everything but the grid bracketing is differentiable
with respect to z.

Tri-grid features (N, 3, 32, 3, 256, 256). PanoHead's tri-grid stores, on three axis-aligned planes,
features whose plane-averaged trilinear sample a small MLP decodes into density and colour. Ours is
built the same way from exact geometry: for every texel line of plane p (in-plane coordinates u, v,
depth axis w) we find where that axis-aligned line first meets the head from the −w side and from
the +w side. A hit at depth w_h with outward normal n carries four channels:

    d = n_w · (w − w_h)     the signed distance to the tangent plane at the hit, which is affine in
                            w and therefore stored *exactly* by the three depth texels (w = −⅓, 0, ⅓);
                            near the surface it equals the SDF to second order;
    m                       the hair label at the hit;
    (o_u, o_v)              the in-plane components of the 3D hair orientation (root → tip) there.

Two hits × four channels × three planes fill channels 0–23, each plane its own block (the planes
are averaged, so blocks must not overlap; the decoder sees every block scaled by ⅓). Channels
24–26 hold the position (x in-plane on plane 0, y and z on plane 2: exact for |x|, |z| ≤ ⅓), 27–29
the appearance (melanin, red, skin tone; constants on planes 0 and 2, APPEARANCE_PLANES), 30–31
are zero. A line that misses the head stores d = +0.1 (outside everywhere) and zeros, one that
starts inside (the neck, which leaves the box) d = −0.1. So the student's MLP must do real work —
choose, among six candidate tangent-plane distances, the hit that governs the point, and blend labels and
orientations accordingly — as it must decode PanoHead's features, while everything it needs is
local in the features, as in PanoHead. Limits: points whose nearest surface is hidden from all six
axis directions (the inner side of a curtain of long hair) are encoded only approximately, and the
hit distances are exact only for |w| ≤ ⅓ on their plane's depth axis (beyond, the zero padding
folds them back to 0 at |w| = ⅔): the top of the head fits, while the neck and long hair below
y = −⅓ are placed exactly only by the x- and z-lines; the position channels are exact down
there too (POSITION_PLANES).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from panohair.geometry.projection import project_orientations
from panohair.render.rays import camera_rays
from panohair.render.sdf2dens import sdf_to_density
from panohair.render.surface import first_sign_change
from panohair.render.volume import march
from panohair.student.trigrid import PLANE_AXES, sampling_layout
from panohair.supervision.gabor import orientation_map
from panohair.teachers.base import TeacherRender
from panohair.teachers.synthetic.fields import STRIPE_WAVELENGTH, SyntheticHeads
from panohair.teachers.synthetic.params import (
    StyleParams,
    param_bounds,
    projection_matrix,
)

LIGHTS = ((0.25, 0.5, 0.83), (-0.3, 0.45, -0.84))
AMBIENT = 0.45
BACKGROUND = 0.82
MISS_DISTANCE = 0.1


def hit_channel(plane: int, side: int) -> int:
    """First channel of the four (d, m, o_u, o_v) that plane ``plane``'s lines hit from ``side``
    (0: from −w, 1: from +w) fill; ``d`` is this channel (see the module docstring)."""
    return 8 * plane + 4 * side


POSITION_PLANES = ((0, 0, 0), (2, 0, 1), (2, 1, 2))
"""(plane, in-plane coordinate 0 = u / 1 = v, world axis) of the position channels 24 + axis:
x as plane 0's u, y and z as plane 2's u and v (PLANE_AXES). Every channel, a constant too, is
exact only for |w| ≤ 1/3 on its plane's depth axis, so these planes' depths are z and x, which the
heads keep within 1/3, and never y, which long hair and the neck leave."""
APPEARANCE_PLANES = (0, 2)
"""Planes holding the appearance channels 27–29, each scaled by 3 / len(APPEARANCE_PLANES) so
that the plane average is the value: the two whose depth axes (z, x) the heads keep within 1/3,
for the same reason as POSITION_PLANES (on plane 1 the bottom of long hair read 2/3 of them)."""


def _lerp_lattice(values: Tensor, dim: int, coords: Tensor, bound: float) -> Tensor:
    """Linear interpolation of ``values`` along dimension ``dim`` (G lattice nodes spanning
    [-bound, bound]) at world coordinates coords (K,), clamped to the end nodes: one axis of
    ``grid_sample(align_corners=True, padding_mode="border")``. Returns values with that
    dimension of size K."""
    g = values.shape[dim]
    f = ((coords / bound + 1) * 0.5 * (g - 1)).clamp(0, g - 1)
    i0 = f.floor().long().clamp(max=g - 2)
    shape = [1] * values.ndim
    shape[dim] = -1
    w = (f - i0).to(values.dtype).view(shape)
    return torch.lerp(values.index_select(dim, i0), values.index_select(dim, i0 + 1), w)


@dataclass(frozen=True)
class SyntheticTeacherConfig:
    beta: float = 5e-4
    """Laplace scale of Eq. 1 for I⁺ and for the density targets."""
    grid_resolution: int = 128
    """Cached SDF grid used to bracket ray crossings and axis-line hits."""
    grid_bound: float = 0.56
    encode_resolution: int = 128
    """Texel lines traced per plane side; features are upsampled bilinearly to 256²."""
    trigrid_resolution: int = 256
    near: float = 2.25
    far: float = 3.3
    coarse_samples: int = 128
    chunk: int = 65536
    cache_size: int = 8
    texture_lod: bool = True
    """Scale the strand-texture wavelength with the render size (0.005 world units at 512², i.e.
    ≈ 4.3 px at every size), so the Gabor filter resolves the strands at training resolutions."""


def _light_dirs(device, dtype) -> Tensor:
    return F.normalize(torch.tensor(LIGHTS, device=device, dtype=dtype), dim=-1)


class SyntheticTeacher:
    """The embedded default teacher (procedural heads with exact ground truth)."""

    name = "synthetic"
    z_dim = 512
    background = BACKGROUND
    """Grey level behind the head in I⁺; the student composites its renders over the same."""
    feature_scale = 10.0
    """The student's feature scale for this teacher (student/model.py StudentConfig): the tri-grid
    holds world distances of ~0.1, seen by the decoder as a plane average (⅓ each)."""

    def __init__(self, config: SyntheticTeacherConfig = SyntheticTeacherConfig(), device="cpu"):
        self.config = config
        self.device = torch.device(device)
        self._grids: OrderedDict[bytes, Tensor] = OrderedDict()
        self.param_offset: Tensor | None = None
        """(P,) offsets added to every style parameter's quantile Φ(u) (params.py), or None: the
        only "weights" of this generator, which pivotal tuning (invert/) fine-tunes. Quantiles
        with an offset may leave (0, 1), so a tuned head can leave the family's ranges."""

    # ------------------------------------------------------------------ fields and caches
    def heads(self, z: Tensor) -> SyntheticHeads:
        z = z.to(self.device)
        if self.param_offset is None:
            return SyntheticHeads.from_latent(z)
        lo, hi = param_bounds(z.dtype, z.device)
        q = torch.special.ndtr(z @ projection_matrix(z.device, z.dtype).t()) + self.param_offset.to(z)
        return SyntheticHeads(StyleParams.from_tensor(lo + (hi - lo) * q))

    def _cache_key(self, zi: Tensor) -> bytes:
        key = zi.cpu().numpy().tobytes()
        if self.param_offset is not None:
            key += self.param_offset.detach().to("cpu", torch.float32).numpy().tobytes()
        return key

    def sdf_grid(self, z: Tensor) -> Tensor:
        """Exact SDF on the cached grid: (N, 1, G, G, G) indexed [n, 0, k(z), j(y), i(x)]."""
        out = []
        for zi in z.detach().to(self.device, torch.float32):
            key = self._cache_key(zi)
            if key not in self._grids:
                self._grids[key] = self._build_grid(zi[None])
                if len(self._grids) > self.config.cache_size:
                    self._grids.popitem(last=False)
            self._grids.move_to_end(key)
            out.append(self._grids[key])
        return torch.cat(out)

    @torch.no_grad()
    def _build_grid(self, z: Tensor) -> Tensor:
        g, b = self.config.grid_resolution, self.config.grid_bound
        heads = self.heads(z)
        ax = torch.linspace(-b, b, g, device=self.device)
        zz, yy, xx = torch.meshgrid(ax, ax, ax, indexing="ij")
        pts = torch.stack([xx, yy, zz], -1).reshape(1, -1, 3)
        vals = torch.cat([heads.sdf(p) for p in pts.split(self.config.chunk * 4, dim=1)], dim=1)
        return vals.reshape(1, 1, g, g, g)

    def _grid_lookup(self, grid: Tensor, points: Tensor) -> Tensor:
        """Trilinear grid SDF (N, M) at points (N, M, 3); clamped to the border outside the grid."""
        n, m, _ = points.shape
        coords = (points / self.config.grid_bound).reshape(n, m, 1, 1, 3)
        return F.grid_sample(grid, coords, mode="bilinear", padding_mode="border", align_corners=True).reshape(n, m)

    def density(self, z: Tensor, points: Tensor, beta: float | None = None) -> Tensor:
        """Eq. 1 density (N, M) of the exact SDF at points (N, M, 3)."""
        return sdf_to_density(self.heads(z).sdf(points.to(self.device)), self.config.beta if beta is None else beta)

    def surface_density(self, beta: float | None = None) -> float:
        """σ at s = 0 for Eq. 1 with this β: (1/β)·Ψ(0) = 1/(2β)."""
        return 0.5 / (self.config.beta if beta is None else beta)

    # ------------------------------------------------------------------ surface finding
    def _march_depths(self, near: float, far: float, device: torch.device) -> Tensor:
        """(S,) depths of the grid march along every ray, S = config.coarse_samples."""
        return torch.linspace(near, far, self.config.coarse_samples, device=device)

    def _axis_line_samples(self, grid: Tensor, axes: tuple[int, int, int], centres: Tensor,
                           near: float, far: float) -> tuple[Tensor, Tensor]:
        """The grid march of the tri-grid's texel lines, for both sides of one plane at once.

        grid: (N, 1, G, G, G) over world (z, y, x); axes: the plane's (u, v, w) world axes;
        centres: (e,) in-plane texel centres. The lines start at w = ∓0.75 and run along ±w, line
        index v·e + u as in :meth:`trigrid`. Returns the trilinear grid SDF (N, e², S) at their
        march depths for the +w lines and for the −w lines: the same values as
        :meth:`_grid_lookup` (trilinear interpolation is separable and these lines are
        axis-aligned on a lattice, so it is three 1-D interpolations over a few planes of the
        grid instead of 2·e²·S scattered trilinear lookups: for the 128² lines of the default
        config, 0.20 s for all three planes against 0.71 s on 2 cores).
        """
        au, av, aw = axes
        b = self.config.grid_bound
        dim = {a: 3 - a for a in range(3)}  # world axis → dimension of grid[:, 0]
        inplane = _lerp_lattice(_lerp_lattice(grid[:, 0], dim[au], centres, b), dim[av], centres, b)
        inplane = inplane.permute(0, dim[av], dim[au], dim[aw])  # (N, e_v, e_u, G_w)
        t = self._march_depths(near, far, grid.device)
        n, e = grid.shape[0], centres.shape[0]
        out = []
        for sign in (1.0, -1.0):
            w = torch.tensor(-sign * 0.75, device=grid.device) + t * sign  # origin + t · direction
            out.append(_lerp_lattice(inplane, 3, w, b).reshape(n, e * e, -1))
        return out[0], out[1]

    def _trace(self, heads: SyntheticHeads, grid: Tensor, origins: Tensor, dirs: Tensor,
               near: float, far: float, samples: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """First crossing depth t (N, R) and hit mask (N, R) of unit rays, exact to ~1e-5.

        samples: the grid SDF (N, R, S) at the march depths, when the caller has it
        (:meth:`_axis_line_samples`); else it is looked up here."""
        cfg = self.config
        t = self._march_depths(near, far, origins.device).to(origins.dtype)
        s_count = t.shape[0]
        with torch.no_grad():
            if samples is not None:
                t_hit, hit = first_sign_change(samples, t.expand_as(samples))
            else:
                t_hit, hit = [], []
                for o, d in zip(origins.split(cfg.chunk // 4, 1), dirs.split(cfg.chunk // 4, 1)):
                    pts = o[:, :, None] + t[None, None, :, None] * d[:, :, None]
                    sdf = self._grid_lookup(grid, pts.reshape(o.shape[0], -1, 3)).reshape(*o.shape[:2], s_count)
                    th, h = first_sign_change(sdf, t.expand_as(sdf))
                    t_hit.append(th)
                    hit.append(h)
                t_hit, hit = torch.cat(t_hit, 1), torch.cat(hit, 1)
        # The exact refinement runs on bracketed rays only (per head: counts differ).
        t_out = torch.full_like(t_hit, far)
        ok_out = torch.zeros_like(hit)
        for i in range(t_hit.shape[0]):
            idx = hit[i].nonzero().squeeze(-1)
            if idx.numel() == 0:
                continue
            t_i, ok_i = self._refine(heads.select(slice(i, i + 1)), origins[i:i + 1, idx],
                                     dirs[i:i + 1, idx], t_hit[i:i + 1, idx], far)
            rows = (torch.full_like(idx, i), idx)
            t_out, ok_out = t_out.index_put(rows, t_i[0]), ok_out.index_put(rows, ok_i[0])
        return t_out, ok_out

    def _refine(self, heads: SyntheticHeads, origins: Tensor, dirs: Tensor, t_hit: Tensor,
                far: float) -> tuple[Tensor, Tensor]:
        """Exact crossing depth (N, R) and success mask of rays bracketed near ``t_hit`` (N, R)."""
        cfg = self.config
        # Secant iterations on the exact SDF from the grid's estimate, then one differentiable
        # Newton step with the (detached) slope: dt/dz = -(∂s/∂z)/(∂s/∂t), the implicit derivative.
        # An entering crossing has ∂s/∂t < 0; the slope is kept below -0.05 so that grazing rays
        # take bounded steps, and a converged ray (step ≈ 0) keeps its last slope.
        voxel = 2.0 * cfg.grid_bound / (cfg.grid_resolution - 1)

        def sdf_at(tt: Tensor) -> Tensor:
            return heads.sdf(origins + tt[..., None] * dirs)

        def secant(tt: Tensor, ss: Tensor, slope: Tensor, sdf_fn, steps: int):
            for _ in range(steps):
                t_new = tt - (ss / slope).clamp(-voxel, voxel)
                s_new = sdf_fn(t_new)
                dt = t_new - tt
                moved = dt.abs() > 1e-7
                slope = torch.where(moved, (s_new - ss) / torch.where(moved, dt, torch.ones_like(dt)), slope)
                slope = slope.clamp_max(-0.05)
                tt, ss = t_new, s_new
            return tt, ss, slope

        with torch.no_grad():
            t1 = t_hit
            t1, s1, slope = secant(t1, sdf_at(t1), torch.full_like(t1, -1.0), sdf_at, 6)
            # A grid bracket that was a near miss (a ray grazing a thin gap, where the trilinear
            # grid underestimates the SDF) has no crossing there: sphere-trace on to the next one.
            stuck = s1 > 1e-4
            hit = torch.ones_like(stuck)
            if stuck.any():
                idx = stuck.nonzero(as_tuple=True)
                o_s, d_s = origins[idx][None], dirs[idx][None]

                def sdf_stuck(tt: Tensor) -> Tensor:
                    return heads.sdf(o_s + tt[..., None] * d_s)

                tt = t1[idx][None]
                # A ray stops when it converges or passes far + 4 voxels: either way every later
                # step changes nothing it returns (the secant steps below move it by at most
                # 3 voxels, so one past that bound still ends beyond far, a miss), and the
                # loop ends when no ray moves.
                for _ in range(48):
                    ss = sdf_stuck(tt)
                    moving = (ss > 1e-5) & (tt <= far + 4 * voxel)
                    if not moving.any():
                        break
                    tt = tt + torch.where(moving, ss.clamp_min(2e-5), torch.zeros_like(ss))
                tt, ss, sl = secant(tt, sdf_stuck(tt), torch.full_like(tt, -1.0), sdf_stuck, 3)
                t1, s1, slope = t1.index_put(idx, tt[0]), s1.index_put(idx, ss[0]), slope.index_put(idx, sl[0])
                hit = hit & ~(stuck & (t1 > far))
        s = sdf_at(t1)
        t_final = t1 - (s / slope).clamp(-voxel, voxel)
        ok = hit & (s.detach().abs() < 5e-3)
        return torch.where(ok, t_final, torch.full_like(t_final, far)), ok

    # ------------------------------------------------------------------ rendering
    def _shade(self, heads: SyntheticHeads, origins: Tensor, dirs: Tensor, t_hit: Tensor,
               stripe_wavelength: float = STRIPE_WAVELENGTH) -> dict[str, Tensor]:
        """Opacity (N, R), lit colour (N, R, 3), hair label (N, R), orientation (N, R, 3) of rays
        (N, R, 3) that cross the surface at depth t_hit (N, R)."""
        cfg = self.config
        surf = origins + t_hit[..., None] * dirs
        _, g = heads.sdf_grad(surf)
        normal = F.normalize(g, dim=-1)
        # Eq. 1 + Eq. 3 on twelve samples around the crossing, spaced β in SDF units: along the
        # ray that is β / |cos(incidence)|, so oblique rays still get through the whole ramp.
        cos = (normal * dirs).sum(-1).abs().detach().clamp_min(0.08)
        n, r = t_hit.shape
        offsets = cfg.beta * torch.linspace(-4.0, 8.0, 12, device=surf.device)
        tw = t_hit[..., None] + offsets / cos[..., None]
        pts = origins[:, :, None] + tw[..., None] * dirs[:, :, None]
        sdf_w = heads.sdf(pts.reshape(n, -1, 3)).reshape(n, r, -1)
        opacity = march(sdf_w, tw, None, lambda s: sdf_to_density(s, cfg.beta))["opacity"]
        lights = _light_dirs(surf.device, surf.dtype)
        lambert = (normal @ lights.T).clamp_min(0).sum(-1).clamp_max(1)
        shade = AMBIENT + (1 - AMBIENT) * lambert
        return {
            "opacity": opacity,
            "colour": (heads.albedo(surf, stripe_wavelength) * shade[..., None]).clamp(0, 1),
            "label": heads.hair_label(surf, soft=5e-4),
            "orientation": heads.orientation(surf),
        }

    def render(self, z: Tensor, cameras: Tensor, resolution: int = 512, gabor: bool = True) -> TeacherRender:
        """Render each latent z[i] (N, 512) from camera cameras[i] (N, 25) at ``resolution``²."""
        z = z.to(self.device)
        cameras = cameras.to(self.device, torch.float32)
        if cameras.shape[0] != z.shape[0]:
            raise ValueError(f"need one camera per latent: {cameras.shape[0]} cameras, {z.shape[0]} latents")
        heads = self.heads(z)
        grid = self.sdf_grid(z)
        origins, dirs = camera_rays(cameras, resolution)
        cfg = self.config
        t_hit, hit = self._trace(heads, grid, origins, dirs, cfg.near, cfg.far)

        surf = origins + t_hit[..., None] * dirs
        n, r = t_hit.shape
        # Shading runs on the rays that hit (per head, since counts differ), then is scattered back.
        wavelength = STRIPE_WAVELENGTH * (512 / resolution if cfg.texture_lod else 1.0)
        shapes = {"opacity": (), "colour": (3,), "label": (), "orientation": (3,)}
        shaded = {k: surf.new_zeros(n, r, *shape) for k, shape in shapes.items()}
        for i in range(n):
            idx = hit[i].nonzero().squeeze(-1)
            if idx.numel() == 0:
                continue
            sh = self._shade(heads.select(slice(i, i + 1)), origins[i:i + 1, idx], dirs[i:i + 1, idx],
                             t_hit[i:i + 1, idx], wavelength)
            rows = (torch.full_like(idx, i), idx)
            shaded = {k: v.index_put(rows, sh[k][0]) for k, v in shaded.items()}
        opacity, colour, label, orientation = (shaded[k] for k in shapes)

        a = opacity[..., None]
        image = a * colour + (1 - a) * BACKGROUND
        theta, weight = project_orientations(surf, orientation, cameras)
        s = resolution

        def img(x: Tensor, c: int) -> Tensor:
            return x.reshape(n, s, s, c).permute(0, 3, 1, 2)

        hair_mask = img(opacity * label, 1)
        face_mask = img(opacity * (1 - label), 1)
        out = TeacherRender(
            image=img(image, 3),
            hair_mask=hair_mask,
            face_mask=face_mask,
            background=img(1 - opacity, 1),
            extras={
                "depth": img(t_hit, 1),
                "theta_true": theta.reshape(n, s, s),
                "theta_weight": (weight * hit).reshape(n, s, s),
                "surface_points": surf,
                "orientation_true": orientation,
                "hit": hit,
            },
        )
        if gabor:
            out.gabor = orientation_map(out.image.detach())
        return out

    def render_soft(self, z: Tensor, cameras: Tensor, resolution: int, tau: float = 0.004) -> Tensor:
        """I⁺ (N, 3, S, S) with a soft silhouette, for inversion (invert/pti.py).

        In :meth:`render` a ray that misses the head is background whatever z is, so an image loss
        cannot grow the silhouette and pulls it in only through grazing rays. Here a ray that
        misses is painted, with opacity sigmoid(−s_min/τ), the lit colour of its point closest to
        the surface (s_min: the SDF's minimum along the ray, found on the cached grid and evaluated
        exactly there, so it is differentiable in z). Rays that hit are as in :meth:`render`.
        """
        out = self.render(z, cameras, resolution, gabor=False)
        cfg = self.config
        hit = out.extras["hit"]
        origins, dirs = camera_rays(cameras.to(self.device, torch.float32), resolution)
        heads, grid = self.heads(z.to(self.device)), self.sdf_grid(z)
        t = torch.linspace(cfg.near, cfg.far, 64, device=origins.device)
        with torch.no_grad():
            pts = origins[:, :, None] + t[None, None, :, None] * dirs[:, :, None]
            coarse = self._grid_lookup(grid, pts.reshape(origins.shape[0], -1, 3)).reshape(*origins.shape[:2], -1)
            t_min = t[coarse.argmin(-1)]
        p = origins + t_min[..., None] * dirs
        sdf, g = heads.sdf_grad(p)
        lights = _light_dirs(p.device, p.dtype)
        shade = AMBIENT + (1 - AMBIENT) * (F.normalize(g, dim=-1) @ lights.T).clamp_min(0).sum(-1).clamp_max(1)
        wavelength = STRIPE_WAVELENGTH * (512 / resolution if cfg.texture_lod else 1.0)
        colour = (heads.albedo(p, wavelength) * shade[..., None]).clamp(0, 1)
        alpha = torch.sigmoid(-sdf / tau)[..., None]
        edge = alpha * colour + (1 - alpha) * BACKGROUND
        n, s = hit.shape[0], resolution
        edge = edge.reshape(n, s, s, 3).permute(0, 3, 1, 2)
        return torch.where(hit.reshape(n, 1, s, s), out.image, edge)

    # ------------------------------------------------------------------ tri-grid
    @torch.no_grad()
    def trigrid(self, z: Tensor) -> Tensor:
        """Tri-grid features (N, 3, 32, 3, R, R) with R = config.trigrid_resolution (see module doc)."""
        z = z.to(self.device)
        cfg = self.config
        heads = self.heads(z)
        grid = self.sdf_grid(z)
        n, e = z.shape[0], cfg.encode_resolution
        centres = (torch.arange(e, device=self.device, dtype=torch.float32) + 0.5) / e - 0.5
        depth = torch.tensor([-1 / 3, 0.0, 1 / 3], device=self.device)
        feats = torch.zeros(n, 3, 32, 3, e, e, device=self.device)
        vv, uu = torch.meshgrid(centres, centres, indexing="ij")  # row = v (H), column = u (W)
        for p, (au, av, aw) in enumerate(PLANE_AXES):
            line_samples = self._axis_line_samples(grid, (au, av, aw), centres, 0.0, 1.5)
            for side, sign in enumerate((1.0, -1.0)):
                origins = torch.zeros(n, e * e, 3, device=self.device)
                origins[..., au] = uu.reshape(-1)
                origins[..., av] = vv.reshape(-1)
                origins[..., aw] = -sign * 0.75
                dirs = torch.zeros_like(origins)
                dirs[..., aw] = sign
                t, hit = self._trace(heads, grid, origins, dirs, 0.0, 1.5, line_samples[side])
                pts = origins + t[..., None] * dirs
                flow = heads.flow(pts)
                _, g = heads.sdf_grad(pts)
                nrm = F.normalize(g, dim=-1)
                w_hit = pts[..., aw]
                d = nrm[..., aw, None] * (depth - w_hit[..., None])  # (N, e², 3) over depth texels
                # A line that misses is outside everywhere; one that starts inside (the neck
                # leaving the box) is inside until its first crossing.
                starts_inside = line_samples[side][..., :1] < 0  # the march's first sample is at the origin
                miss = torch.where(starts_inside, -MISS_DISTANCE, MISS_DISTANCE).expand_as(d)
                d = torch.where(hit[..., None], d, miss)
                lab = heads.hair_label(pts) * hit
                o = flow["orientation"] * hit[..., None]
                base = hit_channel(p, side)
                block = torch.stack([d, lab[..., None].expand_as(d), o[..., au, None].expand_as(d),
                                     o[..., av, None].expand_as(d)], dim=1)  # (N, 4, e², 3)
                feats[:, p, base: base + 4] = block.reshape(n, 4, e, e, 3).permute(0, 1, 4, 2, 3)
        # Position: each world axis in-plane on a plane whose depth is x or z (POSITION_PLANES).
        # On y's own depth axis (the earlier encoding) y folded back beyond |y| = 1/3 and read
        # −0.5 as −0.17, so the student could not cancel its sphere term below the chin (the
        # neck and long hair ended at y ≈ −0.43).
        for p, au, a in POSITION_PLANES:
            feats[:, p, 24 + a] = (uu if au == 0 else vv)[None, None].expand(n, 3, e, e)
        params = heads.params
        appearance = torch.stack([params.melanin, params.red, params.skin_tone], -1).to(self.device)
        share = 3 / len(APPEARANCE_PLANES)  # the planes are averaged
        feats[:, list(APPEARANCE_PLANES), 27:30] = share * appearance[:, None, :, None, None, None]
        if cfg.trigrid_resolution != e:
            flat = feats.reshape(n, 3 * 32 * 3, e, e)
            flat = F.interpolate(flat, size=(cfg.trigrid_resolution,) * 2, mode="bilinear", align_corners=False)
            feats = flat.reshape(n, 3, 32, 3, cfg.trigrid_resolution, cfg.trigrid_resolution)
        return sampling_layout(feats)
