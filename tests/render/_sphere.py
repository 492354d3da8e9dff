"""The analytic sphere shared by the rendering tests."""

RADIUS = 0.3


def sphere_sdf(p, r=RADIUS):
    return p.norm(dim=-1) - r


def ray_sphere(o, d, r=RADIUS):
    """Analytic entry depth (…) and hit mask (…), plus the cosine of incidence, in float64."""
    o, d = o.double(), d.double()
    b = (o * d).sum(-1)
    disc = b * b - ((o * o).sum(-1) - r * r)
    hit = disc > 0
    root = disc.clamp_min(0).sqrt()
    return -b - root, hit, root / r
