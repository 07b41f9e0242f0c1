"""The CLI shell: --version, exit codes, and one line on stderr for every argument error, ours or typer's."""

import subprocess
import sys
from pathlib import Path

import pytest

from cli_checks import one_line_error, strict_json
from harnesswam import __version__
from harnesswam.cli import main
from harnesswam.schemas import SCHEMA_NAMES
from harnesswam.skills.example_data import examples_dir

EXAMPLES = Path(str(examples_dir()))


def test_version_and_unknown_command(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["version"]) == 0
    assert capsys.readouterr().out.strip() == __version__
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == __version__
    assert main(["no-such-command"]) == 2
    one_line_error(capsys, "No such command 'no-such-command'", "(see 'harnesswam --help')")


def test_no_command_prints_the_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "Usage: harnesswam" in out and "demos" in out and "eval-progress" in out


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["schema"], "Missing argument 'name'."),
        (["schema", "graph"], "'graph' is not one of 'plan', 'scene', 'compiled', 'decision'"),
        (["compile", "p.json"], "Missing option '--scene'."),
        (["tasks", "--samples", "many"], "Invalid value for '--samples'"),
        (["demo", "--example"], "Option '--example' requires an argument."),
        (["demos", "--episodes", "2", "--out"], "Option '--out' requires an argument."),
        (["eval-progress", "--data", "d", "--tolerance", "-1"], "Invalid value for '--tolerance'"),
        (["record", "--task", "t", "--out", "x.mp4", "--wrist", "--colour"], "No such option: --colour"),
    ],
)
def test_typer_argument_errors_are_one_line_like_ours(
    args: list[str], words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(args) == 2
    one_line_error(capsys, words, f"(see 'harnesswam {args[0]} --help')")


def test_enum_choices_are_listed_in_help(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "200")  # the help panel wraps at the terminal width
    for args, choices in (
        (["schema", "--help"], "plan|scene|compiled|decision|verdict|initial_belief"),
        (["train-progress", "--help"], "cnn|mobilenet|siglip"),
        (["eval-progress", "--help"], "auto|test|val|train|all"),
    ):
        assert main(args) == 0
        assert choices in capsys.readouterr().out, args


def test_every_plan_command_printsstrict_json(capsys: pytest.CaptureFixture[str]) -> None:
    plan, scene = EXAMPLES / "drawer_to_plate.json", EXAMPLES / "drawer_to_plate.scene.json"
    runs = [["schema", name] for name in SCHEMA_NAMES]
    runs += [["compile", str(plan), "--scene", str(scene)], ["tasks", "--json"]]
    runs += [
        ["diagnose", str(plan), "--reference", str(EXAMPLES / "drawer_to_plate.reference.json"), "--scene", str(scene)]
    ]
    for args in runs:
        assert main(args) == 0, args
        assert isinstance(strict_json(capsys.readouterr().out), dict), args
    assert main(["demo"]) == 0
    out = capsys.readouterr().out
    strict_json(out[out.index("\n{") :])


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_a_full_stdout_is_one_error_line_not_a_traceback() -> None:
    with open("/dev/full", "w") as full:
        proc = subprocess.run(
            [sys.executable, "-m", "harnesswam.cli", "schema", "plan"], stdout=full, stderr=subprocess.PIPE, text=True
        )
    assert proc.returncode == 2
    assert proc.stderr.strip() == "harnesswam: error: No space left on device"
