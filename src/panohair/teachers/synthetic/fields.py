"""Analytic fields of the synthetic head-and-hair teacher.

:class:`SyntheticHeads` turns :class:`~panohair.teachers.synthetic.params.StyleParams` into exact
fields over world points x (N, M, 3) — one row of points per head. Every field is a composition of
smooth tensor operations (plus a few hard min / max seams), differentiable w.r.t. the points and
the parameters, follows the points' device and dtype, and has no Python loop over points.

Geometry (world frame of PanoHead: y up, face toward +z; SDF negative inside)
---------------------------------------------------------------------------
* ``head_sdf``: cranium ellipsoid (centre (0, 0.05, −0.02)) ∪ lower-face ellipsoid ∪ chin sphere,
  brow ridge (capsules), eye sockets carved with eyeballs inside, nose (tapered capsule + alae),
  lips, two ears and a vertical neck capsule leaving the box at the bottom. Parts that meet at a
  shallow angle are joined with the polynomial smooth-min, parts that meet at about a right angle
  (ears, neck) with a circular fillet (:func:`round_min`, exact for perpendicular surfaces).
  Ellipsoids use the bound ``k0 (k0 − 1) / k1`` (|∇s| = 1 on the surface).
* ``hair_sdf``: the union (hard min) of

  - the *shell*: the scalp base (cranium ∪ neck, filleted) − T, T = hair_thickness (constant, so
    strands keep their depth), intersected (circular fillet, radius 0.004 + 0.4 T) with the
    *hairline cut*: a cone with its apex at the cranium centre, so that it meets the scalp at about
    a right angle; its elevation is a quadratic in cos φ (φ the azimuth, 0 at the face) through the
    front, temple and nape hairline heights (low front = fringe, high front = receding);
  - the *curtain* (bob / long hair): the cranium SDF evaluated at (x, max(y, y0), z) − T − flare,
    y0 = the cranium's equator, i.e. the shell's equatorial cross-section extruded downward (C¹ at
    y0 and equal to the shell above it), thickening downward (flare, more for long hair), hollow
    (its inner wall 0.005 inside the equatorial cross-section, so it never fills the neck), cut at
    the front by a vertical plane through z = 0.05 perpendicular to the wall, at the top 0.03
    above max(local hairline, equator), and at the bottom at y_end(hair_length) (slightly longer at
    the back, a 7-lobe ripple of the tips), the cuts rounded by circular fillets no wider than
    half the wall.

  Hair volume = {hair_sdf < 0} minus the head {head_sdf < 0}; its inner boundary is the scalp.
  :meth:`SyntheticHeads.hair_cut_excess` tells where a cut (not a wall) bounds the hair.
* ``sdf`` = circular-fillet union of head_sdf and hair_sdf (radius 0.003); ``hair_label`` =
  [hair_sdf < head_sdf]. |∇sdf| ∈ [0.9, 1.1] for ≈ 98 % of the near-surface points.

Orientation and texture
-----------------------
The "across-strand" scalar A(x) (:meth:`SyntheticHeads.strand_coordinate`) is the azimuth of x
around a *flow axis* — vertical through the crown point (crown_dx, crown_dz) near the top, bending
back (logistic in y) to the head's vertical centre axis below the equator, so long hair hangs
straight down — plus a sweep (sweep·0.2·tanh((0.3 − y)/0.2)) plus a curl a·sin(2π f (ℓ − 0.55)),
a = 0.16·curl³, ℓ = (0.35 − y) + distance to the axis (grows from root to tip).
The orientation is o = normalize(∇A × ∇hair_sdf), signed so that o·G > 0 with G ∝ ρ̂ − ŷ (ρ̂ the
horizontal direction away from the flow axis). Hence o ⟂ ∇hair_sdf exactly (tangent to every
level set, so strands traced along o keep their depth) and ∇A·o = 0 (A is constant along o).
∇A is analytic, ∇hair_sdf comes from autograd.

*Singularities.* ∇A × n vanishes on the flow axis (the crown whorl; elsewhere the axis runs inside
the head) and is ill-conditioned where a surface is nearly a level set of A (the curtain's front
faces, which contain the radial direction; the cut faces). There o is blended with a tangent
fallback direction (mostly down, a little away from the axis) with weight
(1 − smoothstep(r·|∇_s A| / 0.25)) / r + 1e-3, where 1 / r is the azimuth's own gradient (r =
distance to the flow axis). So o stays unit, finite and exactly tangent everywhere, and ∇A·o = 0
holds exactly wherever |∇_s A| ≥ 0.25 / r (≥ 92 % of the hair surface for long hair, ≈ 99–100 %
otherwise). The azimuth's gradient uses r² + 1e-8.

The albedo of hair is colour × (1 + 0.45·fade·stripes + 0.12·jitter) with stripes from integer
multiples K of A (integers make the atan2 branch cut invisible): K = 15·2^j for the octave j whose
surface wavelength 2π / (K |∇_s A|) is nearest 0.005 world units (≈ 4.3 px at 512², the Gabor
wavelength), blended continuously with the next octave, plus a 0.3 second harmonic; the contrast
fades where even K = 15 is denser than 0.003 (the crown). Low-frequency integer cosines of A add
per-strand-cluster brightness jitter; low density lets the skin show between strands. Skin:
tone curve pale → dark, with eyes (sclera, iris, pupil), brows (from the hair colour) and lips.
"""

from __future__ import annotations

import math

import torch

from panohair.teachers.synthetic.params import (
    PARAM_NAMES,
    StyleParams,
    latent_from_seed,
    params_from_latent,
)

# Fixed geometry (world units).
CRANIUM_CENTRE = (0.0, 0.05, -0.02)
NECK_Z = -0.045
NECK_TOP_Y = -0.08
NECK_BOTTOM_Y = -1.0  # well below the box: the neck leaves through the bottom face
CURTAIN_FRONT_Z = CRANIUM_CENTRE[2] + 0.07
NAPE_DROP = 0.15  # nape hairline = temple hairline − NAPE_DROP
K_HEAD = 0.025  # smooth-union radius of the big head parts
K_UNION = 0.003  # smooth-union radius of head and hair in sdf()
K_END = 0.02  # rounding of the curtain's bottom end (at most; also ≤ 0.9 × half its thickness)
CURTAIN_INNER = 0.005  # the curtain's inner wall lies this far inside the cranium's equator
AXIS_EPS2 = 1e-8  # regularisation of r² around the flow axis
FALLBACK_SIN = 0.25  # where |∇_s A| < this / r (r: distance to the axis) o blends toward a fallback
CURL_REF = 0.55  # the curl phase is 2πf(ℓ − CURL_REF)
STRIPE_BANDS = (15, 30, 60, 120, 240, 480)
STRIPE_WAVELENGTH = 0.005
STRIPE_MIN_WAVELENGTH = 0.003

SKIN_CURVE = ((0.96, 0.80, 0.71), (0.80, 0.57, 0.43), (0.33, 0.21, 0.15))
HAIR_CURVE = ((0.05, 0.04, 0.035), (0.33, 0.19, 0.10), (0.88, 0.74, 0.50))
RED_CURVE = ((0.40, 0.09, 0.04), (0.72, 0.26, 0.09), (0.95, 0.55, 0.30))
SCLERA = (0.92, 0.91, 0.88)
IRIS = (0.28, 0.18, 0.11)
PUPIL = (0.03, 0.03, 0.03)
LIP = (0.70, 0.33, 0.33)


# ---------------------------------------------------------------------------------------------
# small SDF helpers (operate on per-component tensors, broadcasting (N, 1) params with (N, M))

def smin(a: torch.Tensor, b: torch.Tensor, k: float) -> torch.Tensor:
    """Polynomial smooth minimum with radius k (exact min when |a − b| ≥ k)."""
    h = (0.5 + 0.5 * (b - a) / k).clamp(0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def smax(a: torch.Tensor, b: torch.Tensor, k: float) -> torch.Tensor:
    """Polynomial smooth maximum with radius k."""
    return -smin(-a, -b, k)


def round_max(a: torch.Tensor, b: torch.Tensor, r) -> torch.Tensor:
    """Intersection with a circular fillet of radius r (exact SDF for perpendicular surfaces)."""
    u = (a + r).clamp_min(0.0)
    v = (b + r).clamp_min(0.0)
    return torch.minimum(torch.maximum(a, b), -r + 0.0 * a) + torch.sqrt(u * u + v * v + 1e-20)


def round_min(a: torch.Tensor, b: torch.Tensor, r) -> torch.Tensor:
    """Union with a circular fillet of radius r (exact SDF for perpendicular surfaces)."""
    return -round_max(-a, -b, r)


def ellipsoid_sdf(dx, dy, dz, ax, ay, az):
    """Approximate ellipsoid SDF k0 (k0 − 1) / k1 (exact on the surface, |∇| = 1 there)."""
    k0 = torch.sqrt((dx / ax) ** 2 + (dy / ay) ** 2 + (dz / az) ** 2 + 1e-12)
    k1 = torch.sqrt((dx / (ax * ax)) ** 2 + (dy / (ay * ay)) ** 2 + (dz / (az * az)) ** 2 + 1e-12)
    return k0 * (k0 - 1.0) / k1


def _tapered_capsule(px, py, pz, a, b, ra, rb):
    """Segment a→b ((x, y, z) tuples of (N, 1) tensors) with radius ra → rb (approximate SDF)."""
    bax, bay, baz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    pax, pay, paz = px - a[0], py - a[1], pz - a[2]
    t = ((pax * bax + pay * bay + paz * baz) / (bax * bax + bay * bay + baz * baz)).clamp(0.0, 1.0)
    qx, qy, qz = pax - t * bax, pay - t * bay, paz - t * baz
    return torch.sqrt(qx * qx + qy * qy + qz * qz + 1e-12) - (ra + t * (rb - ra))


def _curve(t: torch.Tensor, pts) -> torch.Tensor:
    """Quadratic Bézier through 3 RGB control points: t (...,) → (..., 3)."""
    p0, p1, p2 = (torch.tensor(p, dtype=t.dtype, device=t.device) for p in pts)
    t = t.unsqueeze(-1)
    return (1 - t) ** 2 * p0 + 2 * t * (1 - t) * p1 + t ** 2 * p2


def _normalize(v: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    return v / torch.sqrt((v * v).sum(-1, keepdim=True) + eps)


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    ax, ay, az = a.unbind(-1)
    bx, by, bz = b.unbind(-1)
    return torch.stack((ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx), -1)


def _sigmoid_step(v: torch.Tensor, width: float) -> torch.Tensor:
    return torch.sigmoid(v / width)


class SyntheticHeads:
    """Exact fields of N procedural heads with hair (see the module docstring for the model).

    Every field method takes world points ``x`` of shape (N, M, 3) (or (1, M, 3) broadcast to every
    head) and returns (N, M) or (N, M, k) tensors in x's dtype and on x's device; the parameters
    are cast to them (gradients flow through the cast).

    Args:
        params: StyleParams with (N,) tensors, e.g. from :func:`params_from_latent`.
    """

    def __init__(self, params: StyleParams):
        self.params = params

    # ---- construction ------------------------------------------------------------------------
    @classmethod
    def from_latent(cls, z: torch.Tensor) -> SyntheticHeads:
        """Heads for latents z (N, 512)."""
        return cls(params_from_latent(z))

    @classmethod
    def from_seed(cls, seed) -> SyntheticHeads:
        """Heads for an int seed or a list of N seeds."""
        return cls(params_from_latent(latent_from_seed(seed)))

    def __len__(self) -> int:
        return len(self.params)

    def detach(self) -> SyntheticHeads:
        """The same heads with parameters cut from any autograd graph."""
        return SyntheticHeads(self.params.detach())

    def select(self, index) -> SyntheticHeads:
        """A sub-batch of heads (int, slice, list or index tensor)."""
        return SyntheticHeads(self.params.select(index))

    # ---- parameters, broadcast to (N, 1) -----------------------------------------------------
    def _check(self, x: torch.Tensor) -> None:
        if x.ndim != 3 or x.shape[-1] != 3:
            raise ValueError(f"points must have shape (N, M, 3), got {tuple(x.shape)}")
        n = len(self)
        if x.shape[0] not in (n, 1) and n != 1:
            raise ValueError(f"points batch {x.shape[0]} does not match {n} heads")

    def _p(self, x: torch.Tensor) -> dict:
        """Parameters and derived per-head quantities as (N, 1) tensors in x's dtype/device."""
        self._check(x)
        P = {n: getattr(self.params, n).to(device=x.device, dtype=x.dtype).unsqueeze(-1)
             for n in PARAM_NAMES}
        _cx, cy, cz = CRANIUM_CENTRE
        ax, ay, az = P["cranium_ax"], P["cranium_ay"], P["cranium_az"]

        def z_front(xv, yv):  # z of the cranium's front surface at (xv, yv)
            return cz + az * torch.sqrt((1 - (xv / ax) ** 2 - ((yv - cy) / ay) ** 2).clamp_min(1e-4))

        P["z_front"] = z_front
        P["eye_x"] = 0.33 * ax
        P["eye_y"] = torch.full_like(ax, 0.018)
        P["eye_zf"] = z_front(P["eye_x"], P["eye_y"])
        P["mouth_y"] = -0.088 - 0.6 * P["jaw_drop"]
        P["mouth_zf"] = z_front(torch.zeros_like(ax), P["mouth_y"])
        # hair
        L = P["hair_length"]
        P["y_end"] = 0.13 - 0.64 * L.clamp_min(1e-6) ** 1.2
        P["k_cut"] = 0.004 + 0.4 * P["hair_thickness"]
        P["end_phase"] = 2.0 * math.pi * P["texture_phase"]
        P["flare"] = 0.003 + 0.02 * L * L
        # fillets of the curtain's edges stay below its half thickness (else a ridge appears)
        half = 0.5 * (P["hair_thickness"] + CURTAIN_INNER)
        P["k_front"] = torch.minimum(P["k_cut"], 0.9 * half)
        drop_end = (cy - P["y_end"]).clamp_min(0.0)
        half_end = half + 0.5 * P["flare"] * (1.0 - torch.exp(-(drop_end / 0.12) ** 2))
        P["k_end"] = torch.clamp(0.9 * half_end, max=K_END)
        P["curl_amp"] = 0.16 * P["curl"] ** 3
        P["y_nape"] = P["hairline_side"] - NAPE_DROP

        def elevation(y_h, r_axis):  # elevation (from the cranium centre) of the cranium at height y_h
            t = ((y_h - cy) / ay).clamp(-0.999, 0.999)
            return torch.atan2(y_h - cy, r_axis * torch.sqrt(1.0 - t * t))

        # the curtain's front edge: where its cross-section crosses z = CURTAIN_FRONT_Z
        t = (CURTAIN_FRONT_Z - cz) / az
        P["front_x"] = ax * torch.sqrt(torch.clamp(1.0 - t * t, min=1e-4))
        nx, nz = P["front_x"] / (ax * ax), (CURTAIN_FRONT_Z - cz) / (az * az)
        nn = torch.sqrt(nx * nx + nz * nz)
        nx, nz = nx / nn, nz / nn  # the cross-section's normal there; its tangent is (−nz, nx)
        # the cut plane's normal is the tangent (−nz, nx): the face is perpendicular to both walls,
        # so both fillets are exact roundings. (It is then nearly a level set of the strand
        # coordinate A, where the orientation takes its fallback "down"; see the module docstring.)
        P["front_nx"], P["front_nz"] = nx, nz
        P["theta_front"] = elevation(P["hairline_front"], az)
        P["theta_side"] = elevation(P["hairline_side"], ax)
        P["theta_nape"] = elevation(P["y_nape"], az)
        return P

    # ---- geometry ----------------------------------------------------------------------------
    @staticmethod
    def _cranium(px, py, pz, P):
        cx, cy, cz = CRANIUM_CENTRE
        return ellipsoid_sdf(px - cx, py - cy, pz - cz, P["cranium_ax"], P["cranium_ay"], P["cranium_az"])

    def _head(self, px, py, pz, P):
        """(head_sdf, cranium_sdf, neck_sdf), each (N, M)."""
        _cx, _cy, cz = CRANIUM_CENTRE
        cran = self._cranium(px, py, pz, P)
        drop = P["jaw_drop"]
        # lower face and chin
        jaw = ellipsoid_sdf(px, py - (-0.075 - drop), pz - 0.025, P["jaw_width"], 0.105, P["jaw_depth"])
        chin = P["chin"]
        # a large, deeply set sphere: it meets the jaw at a shallow angle (smooth, |∇| ≈ 1)
        chin_sd = torch.sqrt(px ** 2 + (py - (-0.128 - drop)) ** 2 + (pz - (0.062 + 0.026 * chin)) ** 2
                             + 1e-12) - 0.062
        d = smin(cran, jaw, K_HEAD)
        d = smin(d, chin_sd, 0.03)
        # brow ridge
        # brow ridge: a capsule chord along the forehead on each side (|x|), 0.003 proud of it
        zero = torch.zeros_like(P["eye_x"])
        brow_y, brow_x = zero + 0.046, P["eye_x"] + 0.028
        brow = _tapered_capsule(torch.abs(px), py, pz,
                                (zero, brow_y, P["z_front"](zero, brow_y) - 0.009),
                                (brow_x, brow_y, P["z_front"](brow_x, brow_y) - 0.010),
                                zero + 0.012, zero + 0.012)
        d = smin(d, brow, 0.012)
        # eye sockets (carved) and eyeballs
        ex, ey, ezf = P["eye_x"], P["eye_y"], P["eye_zf"]
        adx = torch.abs(px) - ex
        socket = ellipsoid_sdf(adx, py - ey, pz - (ezf + 0.004), 0.024, 0.016, 0.014)
        d = smax(d, -socket, 0.008)
        eyeball = torch.sqrt(adx ** 2 + (py - ey) ** 2 + (pz - (ezf - 0.018)) ** 2 + 1e-12) - 0.016
        d = smin(d, eyeball, 0.003)
        # nose: bridge → tip tapered capsule plus alae
        nl, nw = P["nose_length"], P["nose_width"]
        zero = torch.zeros_like(nl)
        y_a, y_b = zero + 0.028, zero - 0.030
        a = (zero, y_a, P["z_front"](zero, y_a) - 0.006)
        b = (zero, y_b, P["z_front"](zero, y_b) + nl - 0.6 * nw)
        nose = _tapered_capsule(px, py, pz, a, b, 0.008 + zero, 0.6 * nw)
        y_al = zero - 0.036
        alae = ellipsoid_sdf(px, py - y_al, pz - (P["z_front"](zero, y_al) + 0.3 * nl - 0.004), nw, 0.011, 0.014)
        nose = smin(nose, alae, 0.008)
        d = smin(d, nose, 0.012)
        # lips: a slight bulge
        lips = ellipsoid_sdf(px, py - P["mouth_y"], pz - (P["mouth_zf"] + 0.003), 0.032, 0.011, 0.012)
        d = smin(d, lips, 0.01)
        # ears
        es = P["ear_size"]
        ear = ellipsoid_sdf(torch.abs(px) - (0.93 * P["cranium_ax"] + 0.012), py + 0.005, pz - (cz - 0.018),
                            0.016 + 0 * es, 0.034 * es, 0.022 * es)
        d = round_min(d, ear, 0.008)
        neck = self._neck(px, py, pz, P)
        d = round_min(d, neck, K_HEAD)
        return d, cran, neck

    @staticmethod
    def _neck(px, py, pz, P):
        dy_n = py - py.clamp(NECK_BOTTOM_Y, NECK_TOP_Y)
        return torch.sqrt(px ** 2 + dy_n ** 2 + (pz - NECK_Z) ** 2 + 1e-12) - P["neck_radius"]

    def _hairline_cut(self, px, py, pz, P):
        """Hairline cut: ≈ signed distance to a cone with its apex at the cranium centre, so that it
        meets the scalp at nearly a right angle; negative above the hairline (where hair grows).

        The cone's elevation θ_h(φ) is a quadratic in cos φ through the elevations of the front,
        temple and nape hairline heights on the cranium; the distance to the cone in the meridian
        half-plane is sin θ_h·ρ − cos θ_h·dy, divided by its gradient norm along φ.
        """
        cy, cz = CRANIUM_CENTRE[1], CRANIUM_CENTRE[2]
        dz = pz - cz
        dy = py - cy
        rho2 = px * px + dz * dz + 1e-4
        rho = torch.sqrt(rho2)
        c = dz / rho  # cos φ, φ = 0 at the face
        sn = px / rho  # sin φ
        tf, ts, tb = P["theta_front"], P["theta_side"], P["theta_nape"]
        lin = 0.5 * (tf - tb)
        quad = 0.5 * (tf + tb) - ts
        th = ts + c * lin + c * c * quad
        dth_dphi = -(lin + 2.0 * c * quad) * sn
        st, ct = torch.sin(th), torch.cos(th)
        d = st * rho - ct * dy
        g_phi = (ct * rho + st * dy) * dth_dphi / rho
        return d / torch.sqrt(1.0 + g_phi * g_phi)

    def _thickness(self, py, P):
        # Constant: a strand keeps its level set, so any thinning along its way would push deep
        # strands into the scalp. Only the curtain thickens (flare) as it falls.
        return P["hair_thickness"] + 0.0 * py

    def _curtain_top(self, py, cut):
        """Negative below the curtain's top: 0.03 above max(local hairline, equator)."""
        return smin(-cut, py - CRANIUM_CENTRE[1], 0.02) - 0.03

    def _scalp_base(self, px, py, pz, P, cran=None, neck=None):
        """The surface hair grows from: cranium ∪ neck (smooth), so nape hair lies on the neck."""
        if cran is None:
            cran = self._cranium(px, py, pz, P)
        if neck is None:
            neck = self._neck(px, py, pz, P)
        return round_min(cran, neck, K_HEAD)

    def _hair_parts(self, px, py, pz, P, cran=None, neck=None):
        """(shell, shell_wall, curtain, curtain_wall), each (N, M): the two hair solids with their
        cuts, and their walls alone (the cuts can only raise a wall: part ≥ wall)."""
        _cx, cy, cz = CRANIUM_CENTRE
        base = self._scalp_base(px, py, pz, P, cran, neck)
        cut = self._hairline_cut(px, py, pz, P)
        shell_wall = base - self._thickness(py, P)
        shell = round_max(shell_wall, cut, P["k_cut"])
        # curtain: the cross-section at the equator y0 = cy, extruded downward, with a flare
        y_ext = torch.clamp(py, min=cy)  # the equator's cross-section for every y below it
        cran_low = self._cranium(px, y_ext, pz, P)
        drop = (cy - py).clamp_min(0.0)
        flare = P["flare"] * (1.0 - torch.exp(-(drop / 0.12) ** 2))
        outer = cran_low - (self._thickness(py, P) + flare)
        # hollow (never fills the neck); the inner wall sits 0.005 inside the cranium's equator so
        # that the wall overlaps the head there instead of touching it (no zero-gradient seam)
        curtain_wall = torch.maximum(outer, -(cran_low + CURTAIN_INNER))
        # front edge: a vertical plane through the curtain's cross-section at z = CURTAIN_FRONT_Z,
        # perpendicular to it there (so the fillet is an exact rounding), mirrored in x
        front = P["front_nx"] * (pz - CURTAIN_FRONT_Z) - P["front_nz"] * (torch.abs(px) - P["front_x"])
        curtain = round_max(curtain_wall, front, P["k_front"])
        curtain = torch.maximum(curtain, self._curtain_top(py, cut))
        # uneven ends: slightly longer at the back, a gentle ripple of the tips (integer lobes)
        phi = torch.atan2(px, pz - cz)
        y_end = P["y_end"] - 0.012 * (1.0 - torch.cos(phi)) + 0.006 * torch.cos(7.0 * phi + P["end_phase"])
        curtain = round_max(curtain, y_end - py, P["k_end"])
        return shell, shell_wall, curtain, curtain_wall

    def _hair(self, px, py, pz, P, cran=None, neck=None):
        """hair_sdf (N, M) = min(shell, curtain)."""
        shell, _, curtain, _ = self._hair_parts(px, py, pz, P, cran, neck)
        return torch.minimum(shell, curtain)

    # ---- public geometry ---------------------------------------------------------------------
    def head_sdf(self, x: torch.Tensor) -> torch.Tensor:
        """Signed distance to the skin/body surface: x (N, M, 3) → (N, M), negative inside."""
        P = self._p(x)
        px, py, pz = x.unbind(-1)
        return self._head(px, py, pz, P)[0]

    def scalp_base_sdf(self, x: torch.Tensor) -> torch.Tensor:
        """SDF of the surface the hair shell is offset from (cranium ∪ neck): (N, M, 3) → (N, M)."""
        P = self._p(x)
        px, py, pz = x.unbind(-1)
        return self._scalp_base(px, py, pz, P)

    def cranium_sdf(self, x: torch.Tensor) -> torch.Tensor:
        """Signed distance to the cranium ellipsoid alone: x (N, M, 3) → (N, M)."""
        P = self._p(x)
        px, py, pz = x.unbind(-1)
        return self._cranium(px, py, pz, P)

    def hair_sdf(self, x: torch.Tensor) -> torch.Tensor:
        """SDF of the hair solid (shell ∪ curtain, includes the head interior): (N, M, 3) → (N, M)."""
        P = self._p(x)
        px, py, pz = x.unbind(-1)
        return self._hair(px, py, pz, P)

    def hairline_cut(self, x: torch.Tensor) -> torch.Tensor:
        """≈ signed distance to the hairline surface, negative above it (where hair grows): (N, M)."""
        P = self._p(x)
        px, py, pz = x.unbind(-1)
        return self._hairline_cut(px, py, pz, P)

    def hair_cut_excess(self, x: torch.Tensor) -> torch.Tensor:
        """How much the cuts raise hair_sdf above its walls at x: (N, M), ≥ 0.

        For the nearer of the two hair solids (shell, curtain) this is (solid − wall): 0 where the
        hair boundary there is the scalp offset / curtain wall, positive near the hairline, the
        curtain's front edge and its ends. A strand (which keeps its level of hair_sdf) has
        reached the end of the hair where this becomes positive.
        """
        P = self._p(x)
        px, py, pz = x.unbind(-1)
        shell, shell_wall, curtain, curtain_wall = self._hair_parts(px, py, pz, P)
        return torch.where(shell <= curtain, shell - shell_wall, curtain - curtain_wall)

    def sdf_parts(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(head_sdf, hair_sdf), both (N, M), sharing the cranium evaluation."""
        P = self._p(x)
        px, py, pz = x.unbind(-1)
        head, cran, neck = self._head(px, py, pz, P)
        return head, self._hair(px, py, pz, P, cran, neck)

    def sdf(self, x: torch.Tensor) -> torch.Tensor:
        """Full-head SDF = smooth-min(head_sdf, hair_sdf) (k = 0.003): (N, M, 3) → (N, M)."""
        head, hair = self.sdf_parts(x)
        return round_min(head, hair, K_UNION)

    def hair_label(self, x: torch.Tensor, soft: float | None = None) -> torch.Tensor:
        """1 where hair is the nearer surface (hair_sdf < head_sdf), else 0: (N, M).

        With ``soft`` (world units) the step is sigmoid((head_sdf − hair_sdf) / soft).
        """
        head, hair = self.sdf_parts(x)
        if soft is None:
            return (hair < head).to(x.dtype)
        return torch.sigmoid((head - hair) / soft)

    def scalp_mask(self, x: torch.Tensor) -> torch.Tensor:
        """For points on the head surface: 1 where hair grows (cranium above the hairline): (N, M)."""
        P = self._p(x)
        px, py, pz = x.unbind(-1)
        base = self._scalp_base(px, py, pz, P)
        cut = self._hairline_cut(px, py, pz, P)
        return ((cut < -0.002) & (base < 0.004)).to(x.dtype)

    # ---- gradients ---------------------------------------------------------------------------
    def _needs_graph(self, x: torch.Tensor) -> bool:
        if not torch.is_grad_enabled():
            return False
        return x.requires_grad or any(getattr(self.params, n).requires_grad for n in PARAM_NAMES)

    def _value_and_grad(self, fn, x: torch.Tensor):
        """fn(x) (N, M) and its spatial gradient (N, M, 3); differentiable when the caller needs it."""
        create = self._needs_graph(x)
        with torch.enable_grad():
            xg = x if x.requires_grad else x.detach().requires_grad_(True)
            val = fn(xg)
            (g,) = torch.autograd.grad(val.sum(), xg, create_graph=create)
        if not create:
            val, g = val.detach(), g.detach()
        return val, g

    def sdf_grad(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(sdf (N, M), ∇sdf (N, M, 3))."""
        return self._value_and_grad(self.sdf, x)

    def hair_sdf_grad(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(hair_sdf (N, M), ∇hair_sdf (N, M, 3))."""
        return self._value_and_grad(self.hair_sdf, x)

    def head_sdf_grad(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(head_sdf (N, M), ∇head_sdf (N, M, 3))."""
        return self._value_and_grad(self.head_sdf, x)

    def normal(self, x: torch.Tensor) -> torch.Tensor:
        """Unit outward normal ∇sdf / |∇sdf|: (N, M, 3) → (N, M, 3)."""
        return _normalize(self.sdf_grad(x)[1])

    # ---- flow --------------------------------------------------------------------------------
    def _axis(self, py, P):
        """Flow-axis position (ax, az) at height y and its derivatives, all (N, M)."""
        cy, cz = CRANIUM_CENTRE[1], CRANIUM_CENTRE[2]
        w = torch.sigmoid((py - (cy + 0.07)) / 0.03)
        dw = w * (1.0 - w) / 0.03
        return P["crown_dx"] * w, cz + P["crown_dz"] * w, P["crown_dx"] * dw, P["crown_dz"] * dw

    def _strand_coord_and_grad(self, x: torch.Tensor, P):
        """A (N, M), analytic ∇A (N, M, 3), growth direction G (N, M, 3), along-flow ℓ (N, M) and
        the distance to the flow axis r (N, M)."""
        px, py, pz = x.unbind(-1)
        axx, axz, daxx, daxz = self._axis(py, P)
        rx, rz = px - axx, pz - axz
        r2 = rx * rx + rz * rz + AXIS_EPS2
        rh = torch.sqrt(r2)
        a0 = torch.atan2(rx, rz)
        g0x, g0z = rz / r2, -rx / r2
        g0y = (-rz * daxx + rx * daxz) / r2
        # sweep
        th = torch.tanh((0.3 - py) / 0.2)
        sweep = P["sweep"]
        a_sw = sweep * 0.2 * th
        g_sw_y = -sweep * (1.0 - th * th)
        # curl along ℓ
        ell = (0.35 - py) + rh
        lx, lz = rx / rh, rz / rh
        ly = -1.0 - (rx * daxx + rz * daxz) / rh
        om = 2.0 * math.pi * P["curl_freq"]
        amp = P["curl_amp"]
        ph = om * (ell - CURL_REF)  # phase measured from mid-strand: halves its sensitivity to f
        a_c = amp * torch.sin(ph)
        dc = amp * om * torch.cos(ph)
        A = a0 + a_sw + a_c
        gA = torch.stack((g0x + dc * lx, g0y + g_sw_y + dc * ly, g0z + dc * lz), -1)
        G = _normalize(torch.stack((lx, -torch.ones_like(lx), lz), -1))
        return A, gA, G, ell, rh

    def strand_coordinate(self, x: torch.Tensor) -> torch.Tensor:
        """Across-strand scalar A (radians, defined modulo 2π): (N, M, 3) → (N, M)."""
        P = self._p(x)
        return self._strand_coord_and_grad(x, P)[0]

    def flow_length(self, x: torch.Tensor) -> torch.Tensor:
        """Along-flow coordinate ℓ (grows from the crown toward the tips): (N, M, 3) → (N, M)."""
        P = self._p(x)
        return self._strand_coord_and_grad(x, P)[3]

    def flow(self, x: torch.Tensor) -> dict:
        """Everything about the flow at x (N, M, 3), in one pass.

        Returns a dict with ``A`` (N, M), ``grad_A`` (N, M, 3), ``ell`` (N, M), ``hair_sdf`` (N, M),
        ``grad_hair`` (N, M, 3), ``n_hair`` (N, M, 3) unit, ``growth`` G (N, M, 3) unit,
        ``v`` = ∇A × n_hair (N, M, 3; |v| = |surface gradient of A|), ``r_axis`` (N, M) the
        distance to the flow axis, and ``orientation`` (N, M, 3) unit, tangent, signed root → tip.
        """
        P = self._p(x)
        s, gs = self._value_and_grad(self.hair_sdf, x)
        A, gA, G, ell, rh = self._strand_coord_and_grad(x, P)
        n = _normalize(gs)
        v = _cross(gA, n)
        # fallback direction, tangent: mostly down, a little away from the axis (+ a constant so
        # that it never vanishes on the crown)
        rho_hat = G[..., [0, 2]] * math.sqrt(2.0)
        fb = torch.stack((0.3 * rho_hat[..., 0] + 0.01, -torch.ones_like(A), 0.3 * rho_hat[..., 1] + 0.02), -1)
        fb = fb - (fb * n).sum(-1, keepdim=True) * n
        # where the surface is nearly a level set of A (|∇_s A| = |v| below FALLBACK_SIN / r, a
        # quarter of the azimuth's own gradient 1 / r; e.g. the curtain's front edge) ∇A × n is
        # ill-conditioned: blend in the fallback there only
        scale = 1.0 / rh.unsqueeze(-1)
        ratio = (torch.sqrt((v * v).sum(-1, keepdim=True)) / (FALLBACK_SIN * scale)).clamp(0.0, 1.0)
        w = 1.0 - ratio * ratio * (3.0 - 2.0 * ratio)
        v = v * torch.where((v * fb).sum(-1, keepdim=True) >= 0, 1.0, -1.0).to(x.dtype)
        o = _normalize(v + (w * scale + 1e-3) * fb)
        sign = torch.where((o * G).sum(-1, keepdim=True) >= 0, 1.0, -1.0).to(x.dtype)
        return {"A": A, "grad_A": gA, "ell": ell, "hair_sdf": s, "grad_hair": gs, "n_hair": n,
                "growth": G, "v": v, "r_axis": rh, "orientation": o * sign}

    def orientation(self, x: torch.Tensor) -> torch.Tensor:
        """Unit 3D hair orientation o = normalize(∇A × ∇hair_sdf), root → tip: (N, M, 3) → (N, M, 3)."""
        return self.flow(x)["orientation"]

    def growth_direction(self, x: torch.Tensor) -> torch.Tensor:
        """G = normalize(ρ̂ − ŷ), the direction that fixes the orientation's sign: (N, M, 3)."""
        P = self._p(x)
        return self._strand_coord_and_grad(x, P)[2]

    # ---- appearance --------------------------------------------------------------------------
    def skin_colour(self) -> torch.Tensor:
        """(N, 3) skin RGB along the fixed pale → dark curve."""
        return _curve(self.params.skin_tone, SKIN_CURVE)

    def hair_colour(self) -> torch.Tensor:
        """(N, 3) base hair RGB from melanin (black → brown → blond) and red."""
        m = self.params.melanin
        red = (self.params.red ** 3).unsqueeze(-1)
        return (1 - 0.85 * red) * _curve(m, HAIR_CURVE) + 0.85 * red * _curve(m, RED_CURVE)

    def _skin_albedo(self, x, P):
        px, py, pz = x.unbind(-1)
        skin = self.skin_colour().to(device=x.device, dtype=x.dtype).unsqueeze(1)  # (N, 1, 3)
        hair_c = self.hair_colour().to(device=x.device, dtype=x.dtype).unsqueeze(1)
        col = skin.expand(px.shape + (3,)) if skin.shape[0] == px.shape[0] else skin + 0 * px.unsqueeze(-1)
        front = _sigmoid_step(pz - (CRANIUM_CENTRE[2] + 0.10), 0.008)
        ex, ey = P["eye_x"], P["eye_y"]
        adx = torch.abs(px) - ex
        # eyes: sclera, iris, pupil
        e = torch.sqrt((adx / 0.0165) ** 2 + ((py - ey) / 0.0085) ** 2 + 1e-12)
        sclera = _sigmoid_step(1.0 - e, 0.06) * front
        r = torch.sqrt(adx ** 2 + (py - ey) ** 2 + 1e-12)
        iris = _sigmoid_step(0.0068 - r, 0.0005) * sclera
        pupil = _sigmoid_step(0.0028 - r, 0.0004) * sclera
        # brows: arcs above the eyes
        u = adx / 0.028
        b = torch.sqrt(u ** 2 + ((py - (0.047 - 0.004 * u * u)) / 0.0048) ** 2 + 1e-12)
        brow = 0.85 * _sigmoid_step(1.0 - b, 0.08) * front
        # lips and the mouth line
        ly = (py - P["mouth_y"]) / 0.0105
        lipd = torch.sqrt((px / 0.03) ** 2 + ly ** 2 + 1e-12)
        lip = 0.8 * _sigmoid_step(1.0 - lipd, 0.08) * front
        mouth = _sigmoid_step(0.0016 - torch.abs(py - P["mouth_y"]), 0.0005) * lip
        # soft cheek tint and darker nostrils are left to shading
        brow_c = 0.55 * hair_c + 0.10
        col = col * (1 - brow.unsqueeze(-1)) + brow_c * brow.unsqueeze(-1)
        lip_c = skin * torch.tensor(LIP, dtype=x.dtype, device=x.device) * 1.15
        col = col * (1 - lip.unsqueeze(-1)) + lip_c * lip.unsqueeze(-1)
        col = col * (1 - 0.7 * mouth.unsqueeze(-1))
        t = lambda c: torch.tensor(c, dtype=x.dtype, device=x.device)
        col = col * (1 - sclera.unsqueeze(-1)) + t(SCLERA) * sclera.unsqueeze(-1)
        col = col * (1 - iris.unsqueeze(-1)) + t(IRIS) * iris.unsqueeze(-1)
        col = col * (1 - pupil.unsqueeze(-1)) + t(PUPIL) * pupil.unsqueeze(-1)
        return col

    def _stripes(self, F: dict, P, wavelength: float = STRIPE_WAVELENGTH) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Strand texture: (stripes ∈ [−1, 1], contrast fade ∈ [0, 1], cluster jitter), each (N, M).

        The octave K = 15·2^j whose surface wavelength 2π / (K |∇_s A|) is nearest ``wavelength``
        (0.005 by default) is
        blended with the next one by the fractional octave index (continuous, so the texture has
        no seams; K stays an integer so atan2's branch cut is invisible).
        """
        A, ell = F["A"], F["ell"]
        gnorm = torch.sqrt((F["v"] ** 2).sum(-1) + 1e-12)  # |surface gradient of A|
        phase = 2.0 * math.pi * P["texture_phase"]
        k_min, n_oct = STRIPE_BANDS[0], len(STRIPE_BANDS)
        # continuous octave index: K(jf) = k_min·2^jf has wavelength exactly STRIPE_WAVELENGTH
        jf = torch.log2(2.0 * math.pi / (wavelength * k_min * gnorm)).clamp(0.0, n_oct - 1.0)
        j0 = torch.floor(jf).clamp(max=n_oct - 2.0)
        fr = jf - j0
        w1 = fr * fr * (3.0 - 2.0 * fr)  # smoothstep
        k0 = k_min * torch.exp2(j0)
        k1 = 2.0 * k0
        ph0 = phase * (j0 + 1.0) + 0.7 * j0
        ph1 = phase * (j0 + 2.0) + 0.7 * (j0 + 1.0)
        s0 = torch.cos(k0 * A + ph0) + 0.3 * torch.cos(2.0 * k0 * A + 1.7 * phase + 2.1 * j0)
        s1 = torch.cos(k1 * A + ph1) + 0.3 * torch.cos(2.0 * k1 * A + 1.7 * phase + 2.1 * (j0 + 1.0))
        stripes = ((1.0 - w1) * s0 + w1 * s1) / 1.3
        lam_coarsest = 2.0 * math.pi / (k_min * gnorm)
        scale = wavelength / STRIPE_WAVELENGTH
        fade = _sigmoid_step(lam_coarsest - STRIPE_MIN_WAVELENGTH * scale, 0.0004 * scale)
        jitter = (torch.cos(7 * A + phase) * torch.cos(19 * A + 2 * phase)
                  + 0.5 * torch.cos(53 * A + 3 * phase) + 0.3 * torch.sin(2 * math.pi * 4.0 * ell + phase))
        return stripes, fade, jitter / 1.8

    def albedo(self, x: torch.Tensor, stripe_wavelength: float = STRIPE_WAVELENGTH) -> torch.Tensor:
        """Surface colour in [0, 1]: (N, M, 3) → (N, M, 3).

        ``stripe_wavelength`` (world units) selects the strand-texture octave: 0.005 is ≈ 4.3 px in
        a 512² PanoHead render (the Gabor filter's wavelength); renders at other sizes scale it so
        that the texture stays resolvable (mip-mapping), the orientation it encodes unchanged.

        Skin (tone curve, eyes, brows, lips) where the head is the nearer surface, hair elsewhere:
        base colour × (1 + 0.45·fade·stripes + 0.12·jitter), blended toward skin between strands
        when the density is low.
        """
        P = self._p(x)
        F = self.flow(x)
        px, py, pz = x.unbind(-1)
        head = self._head(px, py, pz, P)[0]
        lab = torch.sigmoid((head - F["hair_sdf"]) / 0.0005).unsqueeze(-1)
        skin = self._skin_albedo(x, P)
        stripes, fade, jitter = self._stripes(F, P, stripe_wavelength)
        bright = 1.0 + 0.45 * fade * stripes + 0.12 * jitter
        hair_c = self.hair_colour().to(device=x.device, dtype=x.dtype).unsqueeze(1)
        hair = hair_c * bright.unsqueeze(-1)
        present = 0.5 + 0.5 * stripes * fade  # 1 on a strand, 0 between strands
        cov = 1.0 - (1.0 - P["density"]) * (0.25 + 0.6 * (1.0 - present))  # skin shows through
        cov = cov.clamp(0.0, 1.0).unsqueeze(-1)
        hair = cov * hair + (1 - cov) * skin
        return (lab * hair + (1 - lab) * skin).clamp(0.0, 1.0)
