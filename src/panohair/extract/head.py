"""The student's head mesh: SDF on the extraction grid, marching cubes, labels and orientations.

The paper's inference path: sample the student's SDF on a 512³ grid over [-0.75, 0.75]³, run
marching cubes, and evaluate the hair label and the 3D orientation at the mesh vertices. The grid
comes from :func:`panohair.extract.grid.sparse_sdf_box` (or the dense reference path), so only
cells near the surface are evaluated, and is kept as a :class:`~panohair.extract.grid.BoxGrid`, so
only the box that can hold the surface is stored.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from panohair.extract.grid import BoxGrid, GridSpec, SDFFn, dense_sdf_grid, sparse_sdf_box
from panohair.extract.mesh import marching_cubes, marching_cubes_box, vertex_normals
from panohair.student.model import Student

__all__ = ["HeadMesh", "extract_head", "network_chunk", "student_sdf_fn", "vertex_attributes"]


@dataclass
class HeadMesh:
    """The full head surface with per-vertex hair labels and orientations.

    vertices: (V, 3) float32 world; faces: (F, 3) int64 (closed, outward); hair: (V,) float32 hair
    probability; orientation: (V, 3) float32 unit, sign-free; sdf: the SDF grid it came from
    (indexed [x, y, z] over its ``spec``; kept on the box around the surface); stats: evaluation
    counts and timings.
    """

    vertices: np.ndarray
    faces: np.ndarray
    hair: np.ndarray
    orientation: np.ndarray
    sdf: BoxGrid
    stats: dict = field(default_factory=dict)

    @property
    def spec(self) -> GridSpec:
        """The extraction grid."""
        return self.sdf.spec


def student_sdf_fn(model: Student, trigrid: Tensor) -> SDFFn:
    """The student's SDF for one tri-grid (1, 3, C, D, H, W) as an extraction ``sdf_fn``:
    points (1, M, 3) → (1, M)."""

    def sdf(points: Tensor) -> Tensor:
        return model.sdf(trigrid, points.to(trigrid.dtype))

    return sdf


def network_chunk(device: torch.device) -> int:
    """Points per network call: small on CPU, where the student's (M, 128) activations then stay
    in cache (the 512³ SDF grid of seed 1027: 3.5 s with 2¹⁸ points a call, 2.5 s with 2¹⁴ on 2
    cores), large on a GPU, where each call has a launch cost."""
    return 1 << 14 if torch.device(device).type == "cpu" else 1 << 18


@torch.no_grad()
def vertex_attributes(model: Student, trigrid: Tensor, vertices: np.ndarray,
                      chunk: int | None = None, normals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Hair probability (V,) and unit orientation (V, 3) at world vertices (V, 3), chunked
    (default :func:`network_chunk`). normals (V, 3): the surface's normals there, for a student
    whose orientations lie in the tangent plane (else it computes ∇s itself, by autograd)."""
    dev = trigrid.device
    chunk = network_chunk(dev) if chunk is None else chunk
    hair, orient = [], []
    points = torch.from_numpy(np.ascontiguousarray(vertices, np.float32)).split(chunk)
    tangent = (torch.from_numpy(np.ascontiguousarray(normals, np.float32)).split(chunk) if normals is not None
               else [None] * len(points))
    for part, n in zip(points, tangent):
        prob, direction = model.hair_and_orientation(trigrid, part.to(dev)[None],
                                                     normal=None if n is None else n.to(dev)[None])
        hair.append(prob[0].cpu())
        orient.append(direction[0].cpu())
    if not hair:
        return np.zeros(0, np.float32), np.zeros((0, 3), np.float32)
    return torch.cat(hair).numpy(), torch.cat(orient).numpy()


def _marching_cubes_cropped(grid: BoxGrid) -> tuple[np.ndarray, np.ndarray]:
    """Marching cubes on the bounding box of the inside voxels (plus one voxel): the same mesh as
    on the whole grid (outside that box every value is positive) except for the cap where a shape
    leaves the grid (its interpolation against the padding value shifts by a fraction of a voxel),
    at a fraction of the cost — a head fills about a tenth of the extraction cube. The inside
    voxels all lie in the grid's box, and so does that bounding box (the sparse grid's box is a
    coarse cell wider)."""
    spec = grid.spec
    inside = grid.values < 0
    if not inside.any():
        return marching_cubes(grid.full(), spec.bound)
    start = np.asarray(grid.start, np.int64)
    lo, hi = [], []
    for axis in range(3):
        other = tuple(a for a in range(3) if a != axis)
        idx = np.nonzero(inside.any(axis=other))[0] + start[axis]
        lo.append(max(int(idx[0]) - 1, 0))
        hi.append(min(int(idx[-1]) + 2, spec.resolution))
    return marching_cubes_box(grid.crop(lo, hi), spec.axis()[lo], spec.spacing)


def extract_head(model: Student, trigrid: Tensor, spec: GridSpec | None = None, sparse: bool = True,
                 chunk: int | None = None, progress=None) -> HeadMesh:
    """Head mesh of one tri-grid (1, 3, C, D, H, W) on ``spec`` (default 512³ over ±0.75).

    sparse=False runs the dense reference grid. chunk: points per network call (default
    :func:`network_chunk`). progress: optional callable(done, total) for the grid levels.
    """
    spec = GridSpec() if spec is None else spec
    chunk = network_chunk(trigrid.device) if chunk is None else chunk
    fn = student_sdf_fn(model, trigrid)
    t0 = time.perf_counter()
    if sparse:
        grid, gstats = sparse_sdf_box(fn, spec, device=trigrid.device, chunk=chunk, progress=progress)
    else:
        grid = BoxGrid.whole(dense_sdf_grid(fn, spec, device=trigrid.device, chunk=chunk), spec)
        gstats = {"evaluations": spec.resolution ** 3, "repair": {"evaluations": 0, "seconds": 0.0}}
    t1 = time.perf_counter()
    verts, faces = _marching_cubes_cropped(grid)
    t2 = time.perf_counter()
    # a tangent-plane student reads the mesh's own normals (the same surface, no autograd pass)
    normals = vertex_normals(verts, faces) if model.config.tangent_orientation else None
    hair, orient = vertex_attributes(model, trigrid, verts, normals=normals)
    t3 = time.perf_counter()
    stats = {"grid_evaluations": int(gstats["evaluations"]),
             "grid_repair_evaluations": int(gstats["repair"]["evaluations"]),
             "grid_repair_seconds": float(gstats["repair"]["seconds"]), "grid_seconds": t1 - t0,
             "marching_cubes_seconds": t2 - t1, "attributes_seconds": t3 - t2,
             "vertices": len(verts), "faces": len(faces)}
    return HeadMesh(verts, faces, hair, orient, grid, stats)
