"""Typed configs, one dataclass per command. Defaults live here and only here.

Each field's docstring is its ``--help`` text (tyro reads them). Library functions take these
configs (or plain arguments); the CLI builds them from the command line.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro

from panohair.errors import require


@dataclass
class AnalyticPreviewConfig:
    """Render an analytic head-like SDF with a striped texture through the rendering core, run the
    Gabor filter on it and write PNGs and a report. The foundation's end-to-end check: cameras,
    volume rendering, first-sign-change surface, Plücker projection and Gabor orientation maps."""

    out: Path = Path("out/preview")
    """Output folder (created; existing files in it are replaced)."""
    views: int = 3
    """Number of overlapping views (each overlaps the first by more than 70 %)."""
    resolution: int = 256
    """Image size in pixels (square), 32 to 1024."""
    seed: int = 0
    """Seed of the view sampler."""
    device: str = "cpu"
    """Torch device, e.g. cpu or cuda."""


@dataclass
class TeacherRenderConfig:
    """Render a synthetic-teacher head: images, masks, true and Gabor orientation maps as PNGs,
    and its exact truth (head mesh, hair volume, orientation on the hair surface) in DIR/truth/."""

    seed: int = 0
    """Latent seed (z ~ N(0, I) drawn from this seed)."""
    views: int = 4
    """Number of views, yaw spread evenly over 360° starting frontal."""
    out: Path = Path("out/teacher")
    """Output folder."""
    resolution: int = 512
    """Image size in pixels (square), 64 to 1024."""
    pitch: float = -0.15
    """Pitch offset of every view, radians (negative: camera above the head)."""
    truth_resolution: int = 256
    """Grid size of the exact truth meshes (64 to 512)."""
    device: str = "cpu"
    """Torch device, e.g. cpu or cuda."""


@dataclass
class TrainConfig:
    """Distil a student Ψ from a teacher (the synthetic one by default): a fresh z ~ N(0, I) every
    iteration, k overlapping views, the paper's losses (Eq. 4 and its supplement)."""

    out: Path = Path("runs/student")
    """Run folder: checkpoints (safetensors + JSON), TensorBoard logs, loss curve."""
    steps: int = 2000
    """Total optimisation steps (a resumed run continues up to this number)."""
    latents_per_step: int = 1
    """Latents per step (per process under torchrun)."""
    views: int = 3
    """k views per latent, each overlapping the first by more than 70 %."""
    steps_per_latent: int = 1
    """Consecutive distillation steps that share one latent, its tri-grid and its k teacher views,
    each step rendering the next of those views as its first (1 = the paper's fresh z every step).
    On 2 CPU cores the teacher is ≈ 70 % of a step (tri-grid 1.4 s, three 256² views 1.8 s,
    the student 1.4 s), so 3 makes a step 1.9× cheaper (benchmarks/train_speed.py); the views other than the first overlap
    the rendered one less surely than 70 %."""
    single_view: bool = False
    """Projection loss in the first view only (the paper's ablation)."""
    tangential: bool = True
    """Use the tangential loss L_tan (off for the ablation)."""
    tangential_weight: float = 10.0
    """λ4, the weight of L_tan (the paper's 10). Measured at 30 in one 300-step attribute fit: the
    eval's L_tan about 0.004 lower, the other figures unchanged (stop 37: docs/training/tangential30/,
    docs/known_limits.md, the normal term)."""
    attributes_only: bool = False
    """Train what reads a frozen geometry alone: the label and orientation trunk and heads (hair
    BCE, L_tan, L_proj) and the colour head (image MSE), with the SDF (geometry trunk, readout)
    and β frozen, so the density, occupancy and eikonal terms are not computed. For refining a
    distilled student's labels and orientations, or fitting them and the colour to a geometry
    trained alone, without the distillation wearing that geometry down; needs --warmup-steps 0."""
    student_resolution: int = 64
    """Student render size (full images, one ray per pixel)."""
    teacher_resolution: int = 256
    """Teacher render size for I⁺, I_M and the Gabor map (resampled to the student's size)."""
    coarse_samples: int = 32
    """Stratified samples per student ray."""
    fine_samples: int = 32
    """Importance samples per student ray."""
    lr: float = 1e-3
    """Adam learning rate (at the start of each phase when --lr-end is given)."""
    lr_end: float | None = None
    """Learning rate at the end of each phase — the warm-up [0, warmup_steps) and the distillation
    [warmup_steps, steps) — reached from --lr by a half-cosine in the step (None: constant).
    Measured from the fourth shipped student, geometry-only steps, hair-volume IoU at 256³: 800
    more at 1e-3 (8192 near-surface points) left it unchanged (0.613 → 0.612, seeds 1000–1019);
    600 at 3e-4 then 1000 at 1e-4 raised it from 0.649 to 0.692 (seeds 1000–1009) and the eval
    Chamfer from 0.0057 to 0.0046."""
    density_decay_end: int = 20000
    """Step at which the density loss weight δ(t) reaches 0 (paper: 20k)."""
    eikonal: float = 0.01
    """Weight of the eikonal term (our addition; 0 for the paper's exact loss; why 0.01:
    train/losses.py LossWeights)."""
    warmup_steps: int = 2000
    """Geometry warm-up: the first steps train the SDF with the occupancy and eikonal terms at 3D
    points, nothing rendered (≈ 0.5 s a step on 2 CPU cores); the full distillation follows, from
    a fresh optimiser state."""
    occupancy: float = 1.0
    """Weight of the occupancy term (our addition, × δ(t): moves the initial sphere onto the
    teacher's head, which the density L1 cannot do from afar; 0 for the paper's exact loss)."""
    near_surface: int = 4096
    """Occupancy points per latent drawn around the teacher's surface (N(0, 5 mm²) about crossings
    found by bisection between the uniform box points), besides the uniform ones (0 to 8192; 0:
    uniform only). Measured, 800 geometry steps from one checkpoint: occupancy IoU with the teacher 0.889
    without them, 0.917 with 4096; hair-volume IoU (256³, seeds 1000–1019) 0.566 vs 0.613."""
    normal: float = 0.0
    """Weight of the normal term in the geometry warm-up (ours; 0 = off): 1 − cos between the
    SDF's gradient and the teacher's normal (−∇σ by central differences, any teacher) at the
    near-surface points (needs --near-surface > 0 and --warmup-steps > 0). Why: train/losses.py
    LossWeights."""
    checkpoint_every: int = 100
    """Steps between checkpoints (a killed run loses at most this many)."""
    log_every: int = 10
    """Steps between TensorBoard scalars."""
    image_every: int = 200
    """Steps between TensorBoard image grids."""
    resume: bool = False
    """Continue from the latest checkpoint in --out (exactly: weights, optimiser, RNG, step)."""
    init: Path | None = None
    """Start from this student checkpoint's weights (exported, e.g. the shipped
    src/panohair/assets/student, or a training checkpoint) instead of the geometric
    initialisation: a fine-tune, at step 0 with a fresh optimiser. With --resume the run folder's
    checkpoint wins."""
    seed: int = 0
    """Seed of latents, views and ray jitter."""
    teacher: str = "synthetic"
    """Teacher: synthetic (the embedded default) or panohead (needs --teacher-checkpoint)."""
    teacher_checkpoint: Path | None = None
    """PanoHead checkpoint: the official .pkl (converted in memory) or a convert-panohead output."""
    segmenter: Path | None = None
    """Face-parsing ONNX model giving PanoHead's hair masks (needed to train on PanoHead)."""
    hair_class: int = 17
    """The segmenter's hair label (17 in BiSeNet/CelebAMask-HQ)."""
    hidden: int = 128
    """Width of the student's hidden layers."""
    sdf_experts: int = 0
    """0: the SDF read off the geometry trunk by one Linear (PanoHead's decoder shape, every shipped
    student); K > 0: a gated mixture of K linear readouts of the features (student/model.py)."""
    tangent_orientation: bool = False
    """Project the orientations onto the tangent plane of the student's SDF (L_tan's limit λ4 → ∞,
    exact; student/model.py). Off: the paper's free orientation head."""
    device: str = "cpu"
    """Torch device (cuda under torchrun picks cuda:LOCAL_RANK)."""


@dataclass
class EvalConfig:
    """Evaluate a student on the standard set (DESIGN.md): hair IoU, L_proj, L_tan, Angle3D and
    Chamfer against the synthetic teacher; JSON and a markdown table."""

    checkpoint: Path | None = None
    """Student checkpoint (.safetensors with its .json); default: the shipped one."""
    out: Path = Path("out/eval")
    """Output folder for metrics.json and metrics.md."""
    seeds: str = "1000-1099"
    """Latent seeds, e.g. 1000-1099 or 3,5,8."""
    views: int = 5
    """Views per seed (yaw spread over 360°, pitch within ±15°)."""
    resolution: int = 256
    """Render size of the evaluation views."""
    cache: Path | None = None
    """Teacher-output cache folder (default $PANOHAIR_CACHE or ~/.cache/panohair)."""
    ablation: bool = False
    """Train the paper's four loss settings (multi/single-view L_proj × with/without L_tan) for
    --ablation-steps each (into DIR/ablation/, resumable) and evaluate them; prints the paper's table."""
    ablation_steps: int = 200
    """Training steps per ablation setting (a reduced budget)."""
    ablation_seed: int = 0
    """Training seed of the ablation runs."""
    ablation_steps_per_latent: int = 1
    """--steps-per-latent of the ablation runs (3 gives 1.9× the steps per hour on a CPU)."""
    merge: tuple[Path, ...] = ()
    """metrics.json files of eval runs over disjoint seeds (same checkpoint, views, resolution):
    pool their per-seed rows into one table in --out instead of evaluating."""
    device: str = "cpu"
    """Torch device."""


@dataclass
class HeadOptions:
    """What every command that extracts a head shares (extract, grow, generate, interpolate)."""

    resolution: int = 512
    """Extraction grid points per axis over [-0.75, 0.75]³ (32 to 1024; the paper: 512)."""
    teacher: str = "synthetic"
    """Teacher: synthetic (the embedded default) or panohead (needs --teacher-checkpoint)."""
    teacher_checkpoint: Path | None = None
    """PanoHead checkpoint: the official .pkl (converted in memory) or a convert-panohead output."""
    checkpoint: Path | None = None
    """Student checkpoint (.safetensors with its .json); default: the shipped one."""
    flame: Path | None = None
    """A FLAME model file (generic_model.pkl) as the scalp model instead of the procedural head."""
    flame_masks: Path | None = None
    """FLAME_masks.pkl: take the scalp region from its 'scalp' vertices (with --flame)."""
    depth: float = 0.08
    """Extrusion depth of the hair surface toward the scalp (world units; must reach inside the head)."""
    head_fit: Literal["shell", "teacher", "universal"] = "teacher"
    """How the head model is placed per head: teacher (the universal fit, then its three axes fitted
    to the visible skin above the jaw and the hair's outer surface over the crown, those points
    moved onto the teacher's own surface), shell (the same fit on the student's surface) or
    universal (the paper's universal fit alone); all are then shrunk where the hair shows the model
    too big."""
    lift_views: int = 0
    """Renders of the teacher whose Gabor orientation maps are lifted onto the hair surface, in place
    of the student's orientations where a view sees a vertex with a confident angle (0: off, the
    paper's pipeline; extract/orientation_lift.py)."""
    device: str = "cpu"
    """Torch device."""


@dataclass
class StrandOptions(HeadOptions):
    """Head options plus the strands' (grow, generate, interpolate)."""

    strands: int = 10000
    """Number of strands (1 to 100000)."""
    points: int = 100
    """Points per strand (2 to 1000)."""


@dataclass
class ExtractConfig(HeadOptions):
    """Latent → head mesh (per-vertex hair label and orientation), the hair's outer surface and the
    closed hair volume, as PLYs: DIR/head.ply, DIR/hair_surface.ply, DIR/hair_volume.ply and
    DIR/report.json (timings per stage, counts, checks)."""

    seed: int = 0
    """Latent seed (z ~ N(0, I) drawn from this seed)."""
    out: Path = Path("out/extract")
    """Output folder."""
    dense: bool = False
    """Evaluate the SDF on every grid point (the reference path) instead of coarse-to-fine."""


@dataclass
class GrowConfig(StrandOptions):
    """Latent → hair volume → strands: roots on the covered scalp, growth along the predicted
    orientations, optimisation. Writes the meshes of ``extract`` plus DIR/strands.hair,
    DIR/strands.usdc, DIR/strands.ply and DIR/report.json."""

    seed: int = 0
    """Latent seed (z ~ N(0, I) drawn from this seed)."""
    out: Path = Path("out/grow")
    """Output folder."""


@dataclass
class GenerateConfig(StrandOptions):
    """The main job: latent → head mesh (per-vertex hair label and orientation), hair surface,
    closed hair volume, strands and previews. Writes DIR/head.ply, DIR/hair_surface.ply,
    DIR/hair_volume.ply, DIR/strands.hair, DIR/strands.usdc, DIR/strands.ply, DIR/previews/*.png
    and DIR/report.json (timings per stage, counts, settings)."""

    seed: int = 0
    """Latent seed (z ~ N(0, I) drawn from this seed)."""
    seeds: str | None = None
    """Batch mode: a seed range (e.g. 0-999 or 3,5,8) instead of --seed, one DIR/seed_NNNN folder
    each; under torchrun every process takes its share (seeds[RANK::WORLD_SIZE]). Seeds whose
    report.json exists are skipped, so a batch resumes where it stopped."""
    out: Path = Path("out/generate")
    """Output folder."""
    preview_resolution: int = 256
    """Size of each preview view in pixels."""


@dataclass
class InvertConfig(StrandOptions):
    """A photo → its hairstyle, by Pivotal Tuning Inversion: stage 1 finds the latent whose render
    matches the photo (L2 + SSIM), stage 2 fine-tunes the generator around it; then the full
    pipeline. Writes DIR/input.png, DIR/reconstruction.png, DIR/latent.safetensors,
    DIR/generator_tuned.safetensors, DIR/novel_views.png, DIR/hair_mask.png, DIR/orientation.png,
    DIR/loss_curves.png, everything ``generate`` writes, and DIR/report.json."""

    image: Annotated[Path | None, tyro.conf.arg(metavar="PHOTO")] = None
    """Required: the photo (PNG, JPEG, WebP, BMP, TIFF; colour; at least 64 px on its shorter side); it is
    centre-cropped to a square and resized to --invert-resolution."""
    out: Path = Path("out/invert")
    """Output folder."""
    camera: Path | None = None
    """The photo's camera: a JSON list of 25 numbers (4x4 cam2world + 3x3 intrinsics), {"camera":
    [...]}, or PanoHead's dataset.json (the entry named like the photo). Default: frontal."""
    invert_resolution: int = 128
    """Render size of the inversion (the photo is resized to it)."""
    lpips: Path | None = None
    """LPIPS (AlexNet) weights as safetensors (invert/lpips.py says how to convert the published
    files): adds the perceptual term to both stages. Without it: L2 + SSIM + orientation."""
    latent_steps: int = 60
    """Stage 1 (latent) Adam steps."""
    tune_steps: int = 15
    """Stage 2 (generator fine-tuning) Adam steps."""
    starts: int = 24
    """Random latents tried to start stage 1."""
    seed: int = 0
    """Seed of the random starts and of the strands."""
    resolution: int = 256
    """Extraction grid points per axis over [-0.75, 0.75]³ (32 to 1024)."""
    preview_resolution: int = 256
    """Size of each preview and novel view in pixels."""


@dataclass
class ConvertPanoHeadConfig:
    """Convert an official PanoHead checkpoint (.pkl) to safetensors + JSON, safely: the pickle is
    read by a restricted unpickler that never runs code from the file (the embedded module source
    is only hashed) and refuses every global outside an allow-list. Writes OUT.safetensors and
    OUT.json (G_ema's weights, its configuration, and the source file's SHA-256)."""

    checkpoint: tyro.conf.Positional[Annotated[Path, tyro.conf.arg(metavar="CHECKPOINT.pkl")]]
    """The official checkpoint, e.g. easy-khair-180-gpc0.8-trans10-025000.pkl."""
    out: tyro.conf.Positional[Annotated[Path, tyro.conf.arg(metavar="OUT")]]
    """Output name (.safetensors is appended when missing), or an existing folder."""


@dataclass
class InterpolateConfig(StrandOptions):
    """Hairstyles along the line between two latents: per step the semantics, hair volume and
    strands in DIR/step_KK/, and DIR/contact_sheet.png (one column per step; rows: teacher image,
    hair mask, hair volume, strands)."""

    seeds: tuple[int, ...] = (0, 1)
    """The two end seeds A B."""
    steps: int = 5
    """Number of steps, ends included (2 to 64)."""
    out: Path = Path("out/interpolate")
    """Output folder."""
    resolution: int = 256
    """Extraction grid points per axis (32 to 1024)."""
    strands: int = 3000
    """Strands per step (1 to 100000)."""
    preview_resolution: int = 192
    """Size of each contact-sheet tile in pixels."""


@dataclass
class ViewConfig:
    """Serve what ``generate``, ``invert`` or ``grow`` wrote in a folder as a 3D web viewer (viser):
    head mesh coloured by hair label, hair surface coloured by orientation, semi-transparent hair
    volume and strands, each with a checkbox. Open the printed URL; Ctrl-C stops the server."""

    dir: tyro.conf.Positional[Annotated[Path, tyro.conf.arg(metavar="DIR")]]
    """Output folder of generate, invert or grow (head.ply, hair_surface.ply, hair_volume.ply,
    strands.ply / .hair / .usdc; missing files are skipped)."""
    port: int = 8080
    """HTTP port (the next free one is taken when it is busy)."""
    host: str = "127.0.0.1"
    """Interface to listen on (0.0.0.0 to reach the viewer from other machines)."""
    max_strands: int = 5000
    """Draw at most this many strands (a random subset), so that the browser stays fast."""


MAX_SEED = 2**32 - 1
"""The largest seed: PanoHead's latents come from NumPy's ``RandomState(seed)``, which takes 32 bits."""


def check_seed(seed: int, what: str = "--seed") -> None:
    """InputError unless seed is an integer in [0, MAX_SEED] (a seed names a latent; a negative one
    used to pass every stage up to the strands' root sampling and fail there, minutes in)."""
    require(isinstance(seed, int) and 0 <= seed <= MAX_SEED,
            f"{what} {seed} is out of range [0, {MAX_SEED}]")


def check_config_seeds(cfg) -> None:
    """:func:`check_seed` on every field of a command's config (nested configs included) named
    ``seed``, ``*_seed`` or ``seeds`` (a tuple of seeds), before the command runs."""
    for field in dataclasses.fields(cfg):
        value = getattr(cfg, field.name)
        flag = "--" + field.name.replace("_", "-")
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            check_config_seeds(value)
        elif field.name == "seed" or field.name.endswith("_seed"):
            check_seed(value, flag)
        elif field.name == "seeds" and isinstance(value, tuple):
            for seed in value:
                check_seed(seed, flag)
