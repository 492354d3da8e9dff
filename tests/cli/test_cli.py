"""The command-line contract: --help, --version, one-line errors with exit status 2."""

import os
import subprocess
import sys

import pytest

from panohair import __version__
from panohair.cli import COMMANDS, _one_line, main


def run(*args):
    return subprocess.run(
        [sys.executable, "-m", "panohair.cli", *args], capture_output=True, text=True,
        env={"PANOHAIR_PROGRESS": "0", "PATH": "/usr/bin:/bin"},
    )


def test_version_and_help():
    r = run("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"panohair {__version__}"
    r = run("--help")
    assert r.returncode == 0
    for name in COMMANDS:
        assert name in r.stdout


def test_every_command_has_help():
    for name in COMMANDS:
        r = run(name, "--help")
        assert r.returncode == 0, (name, r.stderr)
        assert "usage: panohair " + name in r.stdout


def test_a_closed_pipe_ends_help_quietly():
    # `panohair extract --help | head`: the reader is gone before the help is written.
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        r = subprocess.run([sys.executable, "-m", "panohair.cli", "extract", "--help"], stdout=write_end,
                           stderr=subprocess.PIPE, text=True, env={"PANOHAIR_PROGRESS": "0", "PATH": "/usr/bin:/bin"})
    finally:
        os.close(write_end)
    assert r.returncode == 141 and "Traceback" not in r.stderr, r.stderr


def test_no_arguments_prints_usage_and_fails():
    r = run()
    assert r.returncode == 2 and "commands:" in r.stdout


@pytest.mark.parametrize(
    "args, fragment",
    [
        (("bogus",), "unknown command 'bogus'"),
        (("preview-analytic", "--views", "abc"), "--views"),
        (("preview-analytic", "--no-such-option", "1"), "--no-such-option"),
        # a negative seed once passed every stage up to the strands' root sampling and raised there
        (("generate", "--seed", "-1", "--out", "unused"), "--seed -1 is out of range"),
        (("teacher", "render", "--seed", "4294967296", "--out", "unused"), "--seed 4294967296 is out of range"),
        (("interpolate", "--seeds", "0", "-3", "--out", "unused"), "--seeds -3 is out of range"),
        (("eval", "--ablation-seed", "-2", "--out", "unused"), "--ablation-seed -2 is out of range"),
    ],
)
def test_bad_input_gives_one_line_and_status_2(args, fragment):
    r = run(*args)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("panohair") and ": error: " in lines[0]
    assert fragment in lines[0]


def test_input_error_from_a_runner_is_one_line(monkeypatch, capsys):
    from panohair import cli
    from panohair.errors import InputError

    def boom(cfg):
        raise InputError("resolution 7 is out of range\n[32, 1024]")

    monkeypatch.setattr(cli, "_runner", lambda path: boom)
    assert main(["preview-analytic"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["panohair preview-analytic: error: resolution 7 is out of range [32, 1024]"]


def test_one_line_condenses_tyro_boxes():
    box = "╭─ Value error ─╮\n│ Error parsing --seed: bad │\n│ ───── │\n│ more │\n╰───╯"
    assert _one_line(box) == "Error parsing --seed: bad"
    # a message wrapped over two lines (tyro's own output for a bad choice) is joined
    wrapped = (" Invalid choice \n ------ \n  invalid choice 'flame' for argument '--head-fit'. Expected one of ('shell',   \n"
               "  'universal').   \n  ------\n  For full helptext, run -c --help \n")
    assert _one_line(wrapped) == "invalid choice 'flame' for argument '--head-fit'. Expected one of ('shell', 'universal')."


@pytest.mark.parametrize("command", [["generate", "--seed", "0"], ["extract", "--seed", "0"], ["grow", "--seed", "0"],
                                     ["interpolate", "--seeds", "0", "1"]])
def test_an_output_folder_that_cannot_be_made_fails_before_the_work(command, tmp_path, monkeypatch, capsys):
    import panohair.extract.pipeline
    import panohair.generate
    import panohair.interpolate

    def work(*args, **kwargs):
        raise AssertionError("the work started before --out was checked")

    for module in (panohair.extract.pipeline, panohair.generate, panohair.interpolate):
        monkeypatch.setattr(module, "setup_extraction", work)
    monkeypatch.setenv("PANOHAIR_PROGRESS", "0")
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert main([*command, "--out", str(blocker / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot create output folder" in err[0], err
