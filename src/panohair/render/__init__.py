"""Rendering: rays (PanoHead cameras), SDF → density (paper Eq. 1), volume rendering (paper Eq. 3,
PanoHead's stratified + importance sampling) and first-sign-change surface points."""

from panohair.render.rays import RayBundle, camera_rays, pixel_uv, random_pixels
from panohair.render.sdf2dens import SDF2Dens, sdf_to_density
from panohair.render.surface import SurfaceHit, find_surface, first_sign_change
from panohair.render.volume import (
    RenderOutput,
    composite,
    importance_depths,
    intervals,
    march,
    render_rays,
    sample_pdf,
    stratified_depths,
)

__all__ = [
    "RayBundle",
    "RenderOutput",
    "SDF2Dens",
    "SurfaceHit",
    "camera_rays",
    "composite",
    "find_surface",
    "first_sign_change",
    "importance_depths",
    "intervals",
    "march",
    "pixel_uv",
    "random_pixels",
    "render_rays",
    "sample_pdf",
    "sdf_to_density",
    "stratified_depths",
]
