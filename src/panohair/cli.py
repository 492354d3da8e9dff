"""The ``panohair`` command line: one program, one subcommand per job.

Each command is a dataclass config (``panohair.config``) parsed by tyro and a runner function
named by a dotted path, imported only when that command runs so that ``--help`` stays fast.
Bad input anywhere (an :class:`~panohair.errors.InputError`, or a parse error) ends in one line on
stderr, ``panohair <command>: error: <reason>``, and exit status 2.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import os
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from panohair import __version__, config
from panohair.errors import InputError


@dataclass(frozen=True)
class Command:
    config: type
    runner: str  # "module:function", imported lazily
    summary: str


COMMANDS: dict[str, Command] = {
    "preview-analytic": Command(
        config.AnalyticPreviewConfig,
        "panohair.render.analytic_preview:run",
        "render an analytic head through the rendering core, with Gabor orientation maps",
    ),
    "teacher render": Command(
        config.TeacherRenderConfig,
        "panohair.teachers.synthetic.export:run",
        "render a synthetic-teacher head (images, masks, orientation maps) and export its truth",
    ),
    "train": Command(
        config.TrainConfig,
        "panohair.train.trainer:run",
        "distil a student from the teacher (single process, or under torchrun)",
    ),
    "generate": Command(
        config.GenerateConfig,
        "panohair.generate:run",
        "the main job: head, hair volume, strands, previews and a report for one latent",
    ),
    "interpolate": Command(
        config.InterpolateConfig,
        "panohair.interpolate:run",
        "semantics, hair volume and strands along the line between two latents, with a contact sheet",
    ),
    "view": Command(
        config.ViewConfig,
        "panohair.viewer.web:run",
        "a 3D web viewer (viser) of a generate/invert/grow output folder: meshes, hair volume, strands",
    ),
    "invert": Command(
        config.InvertConfig,
        "panohair.invert.pipeline:run",
        "a photo to its hairstyle: pivotal tuning inversion, then the full pipeline",
    ),
    "extract": Command(
        config.ExtractConfig,
        "panohair.extract.pipeline:run",
        "latent to head mesh, hair surface and closed hair volume (PLY)",
    ),
    "grow": Command(
        config.GrowConfig,
        "panohair.strands.pipeline:run",
        "latent to hair volume and strands (.hair, USD, PLY)",
    ),
    "eval": Command(
        config.EvalConfig,
        "panohair.eval.evaluate:run",
        "standard metrics of a student on the standard set (JSON + markdown table)",
    ),
    "convert-panohead": Command(
        config.ConvertPanoHeadConfig,
        "panohair.teachers.panohead.convert:run",
        "convert an official PanoHead .pkl to safetensors + JSON without running its code",
    ),
}


def _usage() -> str:
    width = max(len(k) for k in COMMANDS)
    lines = [
        f"panohair {__version__}: hair-strand synthesis on volumetric heads (PanoHair)",
        "",
        "usage: panohair <command> [options]     (panohair <command> --help for its options)",
        "",
        "commands:",
    ]
    lines += [f"  {name:<{width}}  {cmd.summary}" for name, cmd in COMMANDS.items()]
    lines += ["", "options:", "  --help       show this message", "  --version    print the version"]
    return "\n".join(lines)


def _one_line(tyro_output: str) -> str:
    """The first informative line of tyro's boxed error message."""
    lines: list[str | None] = []  # None: a rule across the box
    for raw in tyro_output.splitlines():
        inner = raw.strip(" \t│┃")
        if inner and set(inner) <= set("-─━"):
            lines.append(None)
            continue
        line = re.sub(r"^[\s│╭╰─┃]+|[\s│╮╯─┃]+$", "", raw)
        if line:
            lines.append(line)
    text = [line for line in lines if line is not None]
    if len(text) < 2:
        return text[0] if text else "invalid arguments"
    # tyro prints a title ("Value error", "Unrecognized options", …) then the message, wrapped
    # ("Expected one of ('shell'," / "'universal')."; "Missing from …:" names the argument next):
    # its lines are joined up to a rule or the first that ends a sentence, three at most.
    start = lines.index(text[1])
    message = [text[1]]
    for line in lines[start + 1:start + 3]:
        if line is None or message[-1].endswith(".") or line.startswith(("For full helptext", "Argument helptext")):
            break
        message.append(line)
    return " ".join(message)


def _parse(cmd: Command, name: str, args: Sequence[str]):
    import tyro

    if any(a in ("-h", "--help") for a in args):
        return tyro.cli(cmd.config, args=list(args), prog=f"panohair {name}")
    buf = io.StringIO()
    try:
        with contextlib.redirect_stderr(buf), contextlib.redirect_stdout(buf):
            return tyro.cli(cmd.config, args=list(args), prog=f"panohair {name}")
    except SystemExit as exc:
        if exc.code in (0, None):
            sys.stdout.write(buf.getvalue())
            raise
        raise InputError(f"{_one_line(buf.getvalue())} (see panohair {name} --help)") from None


def _runner(path: str) -> Callable:
    module, func = path.split(":")
    return getattr(importlib.import_module(module), func)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    try:
        try:
            return _main(argv)
        finally:
            sys.stdout.flush()  # here, not at exit, so that a closed pipe is caught below
    except BrokenPipeError:
        # The reader went away (`panohair extract --help | head`): stop quietly, as a shell tool
        # does, and keep the interpreter's final flush from failing again on the closed pipe.
        _silence_stdout()
        return 141


def _main(argv: Sequence[str] | None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0 if args else 2
    if args[0] == "--version":
        print(f"panohair {__version__}")
        return 0
    # Commands are one word ("train") or a group and a word ("teacher render").
    words = 2 if " ".join(args[:2]) in COMMANDS else 1
    name = " ".join(args[:words])
    prog = f"panohair {name}"
    try:
        if name not in COMMANDS:
            raise InputError(f"unknown command {name!r}; commands: {', '.join(COMMANDS)}")
        cmd = COMMANDS[name]
        cfg = _parse(cmd, name, args[words:])
        config.check_config_seeds(cfg)
        _runner(cmd.runner)(cfg)
    except InputError as exc:
        print(f"{prog if name in COMMANDS else 'panohair'}: error: {exc}", file=sys.stderr)
        return InputError.exit_code
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    return 0


def _silence_stdout() -> None:
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (AttributeError, OSError, ValueError):  # no real descriptor (a captured stream)
        pass


if __name__ == "__main__":
    sys.exit(main())
