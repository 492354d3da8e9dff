"""Latent → head mesh → hair surface → closed hair volume, and the files that hold them.

Stages (each timed in the report): the teacher's tri-grid for z; the student's SDF on the
extraction grid (sparse coarse-to-fine by default); marching cubes; hair labels and orientations
at the vertices; the hair's outer surface; the scalp model (procedural, or a FLAME file) placed by
the universal fit, fitted to the head's visible skin and hair shell, read on the teacher's own
surface (:mod:`panohair.volume.head_fit`),
and shrunk where the hair's surface shows it too big (:mod:`panohair.volume.under_hair`); the
extruded, head-subtracted hair volume. ``panohair extract`` runs them and
writes the three PLYs; ``panohair generate`` reuses :func:`extract_latent` and goes on to strands.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from panohair.config import ExtractConfig, HeadOptions
from panohair.devices import resolve_device
from panohair.errors import InputError, require
from panohair.extract.grid import GridSpec
from panohair.extract.hair_surface import HairSurface, hair_surface
from panohair.extract.head import HeadMesh, extract_head
from panohair.extract.mesh import is_manifold, is_watertight, vertex_normals
from panohair.extract.orientation_lift import LIFT_RESOLUTION, lift_from_teacher
from panohair.io.atomic import ensure_dir, write_text
from panohair.io.meshes import write_ply
from panohair.progress import progress_bar
from panohair.student.model import Student
from panohair.volume.hair_volume import HairVolume, hair_volume
from panohair.volume.head_fit import HEAD_FITS, SurfaceFn, place_head_model
from panohair.volume.scalp import ScalpModel, flame_scalp, procedural_scalp

__all__ = ["Extraction", "extract_latent", "extraction_from_head", "head_model_options", "run", "scalp_model", "scalp_report", "sdf_surface", "teacher_surface",
           "write_extraction"]

COMMENT = "panohair; world frame y up, face toward +z, PanoHead units (the head spans about 0.5)"


@dataclass
class Extraction:
    """Everything extracted from one latent (see the module docstring) and the stage timings."""

    head: HeadMesh
    hair: HairSurface
    volume: HairVolume
    scalp: ScalpModel
    timings: dict = field(default_factory=dict)
    trigrid: Tensor | None = None
    """The tri-grid (1, 3, C, D, H, W) it was extracted from (previews reuse it)."""
    z: Tensor | None = None
    """The latent (1, 512), when known."""

    def set_hair_orientation(self, orientation: np.ndarray) -> None:
        """New orientations (H, 3) for the hair surface's vertices, on the hair surface and on the
        head mesh at the same vertices alike (both are written, and the strands read the former)."""
        o = np.ascontiguousarray(orientation, np.float32)
        self.hair.orientation = o
        self.head.orientation = self.head.orientation.copy()  # the caller's arrays stay as they were
        self.head.orientation[self.hair.vertex_index] = o


def scalp_model(flame: Path | None = None, flame_masks: Path | None = None) -> ScalpModel:
    """The procedural scalp, or the user's FLAME file (with its masks file when given)."""
    require(flame_masks is None or flame is not None, "--flame-masks needs --flame")
    return procedural_scalp() if flame is None else flame_scalp(flame, flame_masks)


def extract_latent(model: Student, trigrid: Tensor, scalp: ScalpModel, spec: GridSpec | None = None,
                   sparse: bool = True, depth: float = 0.08, progress=None, head_fit: str = "shell",
                   under_hair: dict | None = None, surface: SurfaceFn | None = None) -> Extraction:
    """All extraction stages for one tri-grid (1, 3, C, D, H, W); ``head_fit``, ``under_hair``
    and ``surface`` (the teacher's, :func:`teacher_surface`): how :func:`place_head_model` places
    the head model."""
    head = extract_head(model, trigrid, spec, sparse=sparse, progress=progress)
    timings = {"sdf_grid": head.stats["grid_seconds"], "marching_cubes": head.stats["marching_cubes_seconds"],
               "vertex_attributes": head.stats["attributes_seconds"]}
    result = extraction_from_head(head, scalp, depth=depth, head_fit=head_fit, under_hair=under_hair,
                                  surface=surface)
    result.timings = {**timings, **result.timings}
    result.trigrid = trigrid
    return result


def extraction_from_head(head: HeadMesh, scalp: ScalpModel, depth: float = 0.08, head_fit: str = "shell",
                         under_hair: dict | None = None, surface: SurfaceFn | None = None) -> Extraction:
    """The stages after the head mesh: its hair surface, the head model ``scalp`` placed under it
    (:func:`place_head_model`) and the closed hair volume. ``extract_latent`` runs them; so does
    anything that changes the head mesh's hair labels afterwards (the labels decide all three)."""
    timings: dict[str, float] = {}
    t = time.perf_counter()
    hair = hair_surface(head.vertices, head.faces, head.hair, head.orientation)
    timings["hair_surface"] = time.perf_counter() - t
    t = time.perf_counter()
    scalp = place_head_model(scalp, head, head_fit, under_hair, surface=surface)
    timings["scalp_fit"] = time.perf_counter() - t
    t = time.perf_counter()
    volume = hair_volume(head, scalp, depth=depth)
    timings["hair_volume"] = time.perf_counter() - t
    return Extraction(head, hair, volume, scalp, timings)


def scalp_report(scalp: ScalpModel) -> dict:
    """How the head model was placed, for report.json."""
    return {"model": scalp.name, "universal_fit": scalp.fit, "stretch": [round(a, 5) for a in scalp.stretch],
            "shrink_under_hair": scalp.shrink}


def write_extraction(result: Extraction, out: Path) -> dict:
    """head.ply (per-vertex ``hair`` and ``orientation_0..2``), hair_surface.ply (``orientation``),
    hair_volume.ply, each written atomically into ``out``. Returns counts and checks for the report."""
    out = ensure_dir(Path(out))
    head, hair, vol = result.head, result.hair, result.volume
    write_ply(out / "head.ply", head.vertices, head.faces,
              {"hair": head.hair, "orientation": head.orientation}, COMMENT)
    write_ply(out / "hair_surface.ply", hair.vertices, hair.faces,
              {"hair": hair.hair, "orientation": hair.orientation}, COMMENT)
    write_ply(out / "hair_volume.ply", vol.vertices, vol.faces, None, COMMENT)
    return {
        "head": {"vertices": len(head.vertices), "faces": len(head.faces),
                 "hair_vertices": int((head.hair >= 0.5).sum())},
        "hair_surface": {"vertices": len(hair.vertices), "faces": len(hair.faces),
                         # the share of its vertices whose orientation the lift (--lift-views) replaced
                         **({"lifted_share": round(head.stats["lift_seen"], 4)} if "lift_seen" in head.stats else {})},
        "hair_volume": {"vertices": len(vol.vertices), "faces": len(vol.faces),
                        "watertight": bool(len(vol.faces) and is_watertight(vol.faces)),
                        "manifold": bool(len(vol.faces) and is_manifold(vol.faces, len(vol.vertices))),
                        "components": vol.stats.get("components", 0)},
    }


@dataclass
class ExtractionSetup:
    """What every extraction of a run shares: the student, the teacher, the scalp model, the grid;
    head_fit: how the head model is placed per head; under_hair: the shrink's settings other than
    its defaults (:func:`~panohair.volume.under_hair.fit_under_hair`; for benchmarks)."""

    model: Student
    teacher: object
    scalp: ScalpModel
    spec: GridSpec
    depth: float
    sparse: bool
    device: torch.device
    seconds: float
    head_fit: str = "teacher"
    under_hair: dict = field(default_factory=dict)
    lift_views: int = 0
    """Views of the teacher whose Gabor orientations are lifted onto the hair surface (0: none;
    :mod:`panohair.extract.orientation_lift`)."""
    lift_resolution: int = LIFT_RESOLUTION
    """Their render size (the Gabor filter is tuned to 512²; tests use less)."""


def setup_extraction(opts: HeadOptions, sparse: bool = True) -> ExtractionSetup:
    """Validate the options and load everything (all bad input fails here, before any work)."""
    from panohair.eval.evaluate import load_student
    from panohair.teachers.registry import TEACHERS, make_teacher

    t0 = time.perf_counter()
    require(opts.teacher in TEACHERS, f"unknown teacher {opts.teacher!r}: choose one of {', '.join(TEACHERS)}")
    spec = GridSpec(opts.resolution, 0.75)  # validates the resolution
    require(opts.depth > 0, f"--depth {opts.depth} must be positive")
    require(opts.head_fit in HEAD_FITS, f"unknown --head-fit {opts.head_fit!r}: choose one of {', '.join(HEAD_FITS)}")
    require(0 <= opts.lift_views <= 64, f"--lift-views {opts.lift_views} is out of range [0, 64]")
    dev = resolve_device(opts.device)
    scalp = scalp_model(opts.flame, opts.flame_masks)
    model, _ = load_student(opts.checkpoint, dev)
    model.eval()
    if opts.checkpoint is None and opts.teacher != "synthetic":
        raise InputError(f"the shipped student was distilled from the synthetic teacher; with --teacher "
                         f"{opts.teacher} pass --checkpoint of a student trained on it")
    teacher = make_teacher(opts.teacher, opts.teacher_checkpoint, device=dev)
    return ExtractionSetup(model, teacher, scalp, spec, opts.depth, sparse, dev, time.perf_counter() - t0,
                           opts.head_fit, lift_views=opts.lift_views)


def extract_seed(setup: ExtractionSetup, seed: int) -> tuple[Extraction, dict]:
    """Extract seed's latent. Returns the extraction and its timings (tri-grid and every stage)."""
    from panohair.teachers.registry import seed_latent

    return extract_z(setup, seed_latent(setup.teacher, seed))


def _surface_fn(inside, device: torch.device | str = "cpu") -> SurfaceFn:
    """A :data:`SurfaceFn` from a torch field ``inside``: points (1, M, 3) → (1, M), positive inside."""

    def surface(points: np.ndarray) -> np.ndarray:
        pts = torch.from_numpy(np.ascontiguousarray(points, np.float32)).to(device)[None]
        with torch.no_grad():
            return inside(pts)[0].cpu().numpy()

    return surface


def teacher_surface(teacher, z: Tensor) -> SurfaceFn:
    """The teacher's surface for latent z (1, Z) as a :data:`SurfaceFn`: its density minus its
    surface density at points (M, 3) (positive inside)."""
    level = teacher.surface_density(None)
    return _surface_fn(lambda p: teacher.density(z, p) - level, z.device)


def sdf_surface(sdf) -> SurfaceFn:
    """An SDF's surface (points (1, M, 3) → (1, M), negative inside) as a :data:`SurfaceFn`: −SDF.
    For the synthetic teacher's exact SDF it crosses zero where :func:`teacher_surface` does."""
    return _surface_fn(lambda p: -sdf(p))


def head_model_options(setup: ExtractionSetup, z: Tensor) -> dict:
    """How the setup places the head model and closes the hair volume for latent z (1, Z): the
    keyword arguments of :func:`extraction_from_head` (and :func:`extract_latent`) after ``scalp``."""
    return {"depth": setup.depth, "head_fit": setup.head_fit, "under_hair": setup.under_hair,
            "surface": teacher_surface(setup.teacher, z) if setup.head_fit == "teacher" else None}


def extract_z(setup: ExtractionSetup, z: Tensor) -> tuple[Extraction, dict]:
    """Extract a latent z (1, 512). Returns the extraction and its timings."""
    z = z.to(setup.device)
    t = time.perf_counter()
    with torch.no_grad():
        trigrid = setup.teacher.trigrid(z)
    t_trigrid = time.perf_counter() - t
    result = extract_latent(setup.model, trigrid, setup.scalp, setup.spec, sparse=setup.sparse,
                            **head_model_options(setup, z))
    result.z = z
    if setup.lift_views > 0:
        t = time.perf_counter()
        lift_hair_orientations(result, setup.teacher, z, setup.lift_views, setup.lift_resolution)
        result.timings["orientation_lift"] = time.perf_counter() - t
    return result, {"trigrid": t_trigrid, **result.timings}


def lift_hair_orientations(ex: Extraction, teacher, z: Tensor, views: int, resolution: int = LIFT_RESOLUTION) -> np.ndarray:
    """Replace the hair surface's orientations (and the head mesh's at those vertices) by the
    teacher's Gabor orientations lifted from ``views`` renders of latent z (1, Z)
    (:mod:`panohair.extract.orientation_lift`); returns the views' total weight per hair vertex
    (H,) (0: no view saw it, its orientation kept); ``ex.head.stats["lift_seen"]``: the share seen."""
    if len(ex.hair.vertices) == 0:
        ex.head.stats["lift_seen"] = 0.0
        return np.zeros(0, np.float32)
    idx = ex.hair.vertex_index
    normals = vertex_normals(ex.head.vertices, ex.head.faces)[idx]
    lifted, weight = lift_from_teacher(teacher, z, torch.from_numpy(ex.hair.vertices),
                                       torch.from_numpy(np.ascontiguousarray(normals, np.float32)),
                                       torch.from_numpy(ex.hair.orientation), views, resolution=resolution)
    ex.set_hair_orientation(lifted.cpu().numpy())
    ex.head.stats["lift_seen"] = float((weight > 0).float().mean())
    return weight.cpu().numpy()


def run(cfg: ExtractConfig) -> None:
    """``panohair extract``."""
    ensure_dir(Path(cfg.out))  # a bad --out fails before the work, not after it
    setup = setup_extraction(cfg, sparse=not cfg.dense)
    with progress_bar() as bar:
        task = bar.add_task("extract", total=2, status="extracting")
        result, timings = extract_seed(setup, cfg.seed)
        bar.update(task, completed=1, status="writing")
        counts = write_extraction(result, cfg.out)
        bar.update(task, completed=2, status="done")
    latent_to_volume = sum(timings.values())
    timings = {"setup": setup.seconds, **timings}
    report = {"seed": cfg.seed, "settings": {k: str(v) for k, v in asdict(cfg).items()},
              "scalp": scalp_report(result.scalp),
              "grid_evaluations": result.head.stats["grid_evaluations"],
              "grid_repair_evaluations": result.head.stats["grid_repair_evaluations"],
              "timings_seconds": {k: round(v, 3) for k, v in timings.items()},
              "latent_to_hair_volume_seconds": round(latent_to_volume, 3), **counts}
    write_text(Path(cfg.out) / "report.json", json.dumps(report, indent=2) + "\n")
    print(json.dumps({"out": str(cfg.out), "latent_to_hair_volume_seconds": report["latent_to_hair_volume_seconds"],
                      "hair_volume": counts["hair_volume"]}))
