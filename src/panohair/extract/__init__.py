"""From an SDF to meshes: grid evaluation, marching cubes, per-vertex attributes."""
