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
    "RayBundle", "camera_rays", "pixel_uv", "random_pixels",
    "SDF2Dens", "sdf_to_density",
    "SurfaceHit", "find_surface", "first_sign_change",
    "RenderOutput", "composite", "importance_depths", "intervals", "march", "render_rays",
    "sample_pdf", "stratified_depths",
]
