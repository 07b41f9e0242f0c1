"""The CLI shell: exit codes and one-line errors for problems outside any one command."""

import subprocess
import sys
from pathlib import Path

import pytest

from harnesswam import __version__
from harnesswam.cli import main


def test_version_and_unknown_command(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["version"]) == 0
    assert capsys.readouterr().out.strip() == __version__
    assert main(["no-such-command"]) == 2
    assert "No such command" in capsys.readouterr().err


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_a_full_stdout_is_one_error_line_not_a_traceback() -> None:
    with open("/dev/full", "w") as full:
        proc = subprocess.run(
            [sys.executable, "-m", "harnesswam.cli", "schema", "plan"], stdout=full, stderr=subprocess.PIPE, text=True
        )
    assert proc.returncode == 2
    assert proc.stderr.strip() == "harnesswam: error: No space left on device"
