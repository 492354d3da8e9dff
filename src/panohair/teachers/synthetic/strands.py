"""True strands of the synthetic teacher: roots on the scalp, strands traced along the exact field.

* :func:`sample_scalp_roots` draws area-uniform points on the scalp (the head surface above the
  hairline): directions uniform on the sphere are mapped onto the cranium ellipsoid, thinned by
  the ellipsoid's area element (so the density is uniform per area), projected onto the head
  surface by Newton steps on head_sdf, and kept where ``scalp_mask`` is 1.
* :func:`trace_strands` starts each strand inside the hair volume, at a random fraction of the local
  hair thickness above its root, and integrates the orientation field with the midpoint rule
  (sign continuity with the previous step; the first step follows the growth sign). After every
  step one Newton step puts the point back on the level set of hair_sdf it started on, so strands
  keep their depth and never drift out of the hair. A strand stops when

  - it reaches the end of the hair: a cut (hairline, the curtain's front edge or its ends) starts
    to bound the hair solid it is on (:meth:`SyntheticHeads.hair_cut_excess` rises 1e-3 above its
    value at the start);
  - it enters the head, leaves the box or reaches ``max_length``;
  - it turns by more than 60° in one step (the crown whorl), or the re-projection diverts a step by
    more than 25° or halves it (the sharp corner where a deep level set meets a cut).

  With ``reasons=True`` it also says, per strand, which of these ended it (:data:`STOP_REASONS`).
  Each polyline is then resampled to ``n_points`` points at equal arclength. Everything is
  vectorised over heads and strands; the only loop is over steps, and each step evaluates only
  the strands still growing.

  The step is 1 mm: tight curls turn by more than 60° in a longer one, which the whorl test reads
  as a stop. At 3 mm (the default until stop 46) 72 % of seed 1008's strands stopped so, and its
  median true length was 0.066 against 0.399 at 1 mm and 0.398 at 0.75 mm (10,000 roots); seed
  1006's 0.13 against 0.32.
"""

from __future__ import annotations

import math

import torch

from panohair.strands.grow import resample_polylines
from panohair.teachers.synthetic.fields import CRANIUM_CENTRE, SyntheticHeads


STOP_REASONS = ("max_length", "turn", "corner", "head", "left_hair", "level_drift", "cut", "box", "start_outside")
"""What ended a true strand (:func:`trace_strands` with ``reasons=True`` gives the index): it reached
``max_length``; it turned by more than 60° in a step; the re-projection diverted or halved a step (a
corner of its level set); it entered the head; it left the hair; it drifted off its level; a cut
began to bound its level set (the end of the hair); it left the box; it started outside the hair."""


def _newton_to_surface(fn_grad, p: torch.Tensor, steps: int) -> torch.Tensor:
    for _ in range(steps):
        s, g = fn_grad(p)
        p = p - (s / (g * g).sum(-1).clamp_min(1e-12)).unsqueeze(-1) * g
    return p


def sample_scalp_roots(heads: SyntheticHeads, n_roots: int,
                       generator: torch.Generator | None = None,
                       device: torch.device | str | None = None,
                       dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Area-uniform roots on each head's scalp.

    Args:
        heads: N synthetic heads.
        n_roots: R roots per head.
        generator: torch.Generator for the random draws (default: a fresh one seeded with 0, so
            the call is deterministic).
        device, dtype: of the returned roots (default: the parameters' device, float32).

    Returns:
        roots: (N, R, 3) points with |head_sdf| < 1e-4 and scalp_mask = 1.
    """
    if n_roots < 1:
        raise ValueError("n_roots must be at least 1")
    if generator is None:
        generator = torch.Generator().manual_seed(0)
    heads = heads.detach()
    device = heads.params.device if device is None else torch.device(device)
    n = len(heads)
    axes = torch.stack((heads.params.cranium_ax, heads.params.cranium_ay, heads.params.cranium_az),
                       -1).to(device=device, dtype=dtype).unsqueeze(1)  # (N, 1, 3)
    centre = torch.tensor(CRANIUM_CENTRE, device=device, dtype=dtype)
    out = torch.zeros(n, n_roots, 3, device=device, dtype=dtype)
    filled = torch.zeros(n, dtype=torch.long, device=device)
    cand = max(4 * n_roots, 256)
    for _ in range(64):
        u = torch.randn(n, cand, 3, generator=generator).to(device=device, dtype=dtype)
        u = u / u.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        keep_p = torch.rand(n, cand, generator=generator).to(device=device, dtype=dtype)
        # area element of the ellipsoid x = D u relative to the sphere: ∝ |D⁻¹ u|
        area = (u / axes).norm(dim=-1) * axes.amin(-1)  # in (0, 1]
        p = centre + axes * u
        p = _newton_to_surface(heads.head_sdf_grad, p, 5)
        s = heads.head_sdf(p)
        ok = (keep_p < area) & (heads.scalp_mask(p) > 0.5) & (s.abs() < 1e-4)
        for i in range(n):  # loop over heads only, to append each head's accepted candidates
            need = n_roots - int(filled[i])
            if need <= 0:
                continue
            got = p[i, ok[i]][:need]
            out[i, filled[i]: filled[i] + got.shape[0]] = got
            filled[i] += got.shape[0]
        if bool((filled >= n_roots).all()):
            return out
    raise RuntimeError("could not find enough scalp roots (is the scalp empty?)")


def trace_strands(heads: SyntheticHeads, roots: torch.Tensor, n_points: int = 100,
                  step: float = 0.001, max_length: float = 1.0,
                  depth: tuple[float, float] = (0.15, 0.85),
                  generator: torch.Generator | None = None,
                  fractions: torch.Tensor | None = None, reasons: bool = False) -> tuple[torch.Tensor, ...]:
    """Grow the true strands from scalp roots.

    Args:
        heads: N synthetic heads (parameters are detached: strands are data, not a graph).
        roots: (N, R, 3) scalp points (e.g. from :func:`sample_scalp_roots`).
        n_points: points per output strand.
        step: integration step (world units).
        max_length: longest strand.
        depth: range of the start height above the root as a fraction of the local hair thickness.
        generator: for the start heights (default: seeded with 0, deterministic).
        fractions: (N, R) start heights as fractions of the local hair thickness, in place of
            the random draw from ``depth`` (to compare with strands that started at known ones).

        reasons: also return what ended each strand.

    Returns:
        points: (N, R, n_points, 3) at equal arclength; point 0 is the start inside the hair volume,
            frac·thickness above the root along the head normal (prepend ``roots`` to connect the
            strand to the scalp).
        lengths: (N, R) strand arclengths.
        reason: (N, R) int64 indices into :data:`STOP_REASONS`, only with ``reasons=True``.
    """
    if roots.ndim != 3 or roots.shape[-1] != 3:
        raise ValueError(f"roots must have shape (N, R, 3), got {tuple(roots.shape)}")
    if generator is None:
        generator = torch.Generator().manual_seed(0)
    heads = heads.detach()
    with torch.no_grad():
        n, r, _ = roots.shape
        _, g_head = heads.head_sdf_grad(roots)
        nrm = g_head / g_head.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        thick = (-heads.hair_sdf(roots)).clamp_min(0.0)
        if fractions is None:
            frac = depth[0] + (depth[1] - depth[0]) * torch.rand(n, r, generator=generator).to(roots)
        else:
            if fractions.shape != (n, r):
                raise ValueError(f"fractions must have shape {(n, r)}, got {tuple(fractions.shape)}")
            frac = fractions.to(roots)
        p = roots + (frac * thick).unsqueeze(-1) * nrm
        s0 = heads.hair_sdf(p)  # the level each strand keeps
        n_steps = math.ceil(max_length / step)
        o_p = heads.flow(p)["orientation"]
        d_prev = o_p.clone()  # both are updated in place below
        # stop once the cuts bound the strand's level set: the excess over the wall grows by 1e-3
        # beyond its value at the start (roots near the hairline may start inside the rounding)
        k_stop = heads.hair_cut_excess(p) + 1e-3
        active = (s0 < 0) & (heads.head_sdf(p) > 0)
        last_disp = d_prev * step
        pts = [p]
        reason = torch.where(active, 0, STOP_REASONS.index("start_outside"))
        for _ in range(n_steps):
            # step only the strands (columns) still growing in some head: most curly and short
            # strands end long before max_length, and the field evaluations dominate
            cols = active.any(0).nonzero().squeeze(-1)
            if len(cols) == 0:
                break
            pc, ac, s0c = p[:, cols], active[:, cols], s0[:, cols]
            o1 = o_p[:, cols]
            dpc, ldc = d_prev[:, cols], last_disp[:, cols]
            o1 = o1 * torch.sign((o1 * dpc).sum(-1, keepdim=True) + 1e-12)
            turn_ok = (o1 * dpc).sum(-1) > 0.5
            pm = pc + 0.5 * step * o1
            o2 = heads.orientation(pm)
            o2 = o2 * torch.sign((o2 * o1).sum(-1, keepdim=True) + 1e-12)
            q = pc + step * o2
            s, g = heads.hair_sdf_grad(q)
            q = q - ((s - s0c) / (g * g).sum(-1).clamp_min(1e-12)).unsqueeze(-1) * g
            Fq = heads.flow(q)
            head_q = heads.head_sdf(q)
            excess_q = heads.hair_cut_excess(q)
            disp = q - pc  # the step actually taken (after the projection)
            dn = disp.norm(dim=-1)
            straight = (disp * ldc).sum(-1) > 0.5 * dn * ldc.norm(dim=-1)
            # the projection must not divert the step (it does where the level set has a corner)
            straight = straight & ((disp * o2).sum(-1) > 0.9 * dn) & (dn > 0.5 * step)
            # in the order of STOP_REASONS[1:]
            passed = torch.stack((turn_ok, straight, head_q > 0, Fq["hair_sdf"] < 0,
                                  (Fq["hair_sdf"] - s0c).abs() < 2e-3, excess_q < k_stop[:, cols], q[..., 1] > -0.5))
            ok = ac & passed.all(0)
            # a stopping strand's reason: the first test it failed
            reason[:, cols] = torch.where(ac & ~ok, (~passed).to(torch.int8).argmax(0) + 1, reason[:, cols])
            okx = ok.unsqueeze(-1)
            p = p.clone()  # the previous step's points stay in pts
            p[:, cols] = torch.where(okx, q, pc)
            d_prev[:, cols] = torch.where(okx, o2, dpc)
            last_disp[:, cols] = torch.where(okx, disp, ldc)
            o_p[:, cols] = torch.where(okx, Fq["orientation"], o_p[:, cols])
            active[:, cols] = ok
            pts.append(p)
        poly = torch.stack(pts, -2)  # (N, R, S, 3)
        points, lengths = resample_polylines(poly, n_points)
        return (points, lengths, reason) if reasons else (points, lengths)
