"""tests/ci_skips.py: with CI set, a skipped test or module fails the run; without it, a skip stays a skip."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).parent

CASES = {
    "test_call.py": "import pytest\n\ndef test_x():\n    pytest.skip('no camera')\n",
    "test_mark.py": "import pytest\n\n@pytest.mark.skipif(True, reason='needs a GPU')\ndef test_x():\n    pass\n",
    "test_module.py": "import pytest\n\npytest.importorskip('no_such_module_anywhere')\n\ndef test_x():\n    pass\n",
}


def _run(directory: Path, ci: str | None, *extra: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "CI"} | {"PYTHONPATH": str(TESTS)}
    env["PYTEST_DISABLE_PLUGIN_AUTOLOAD"] = "1"  # only the plugin under test
    if ci is not None:
        env["CI"] = ci
    args = ["-q", "-rA", "-p", "ci_skips", "-p", "no:cacheprovider", "--continue-on-collection-errors"]
    args += ["--rootdir", str(directory)]
    args += ["-c", str(directory / "pytest.ini"), *extra, str(directory)]
    return subprocess.run([sys.executable, "-m", "pytest", *args], capture_output=True, text=True, env=env)


def test_a_skip_fails_the_run_only_when_ci_is_set(tmp_path: Path) -> None:
    (tmp_path / "pytest.ini").write_text("[pytest]\n")
    (tmp_path / "test_ok.py").write_text("def test_ok():\n    pass\n")
    for name, source in CASES.items():
        (tmp_path / name).write_text(source)
    relaxed = _run(tmp_path, None)
    assert relaxed.returncode == 0 and "1 passed, 3 skipped" in relaxed.stdout, relaxed.stdout
    strict = _run(tmp_path, "1")
    assert strict.returncode == 1, strict.stdout
    for reason in ("no camera", "needs a GPU", "no_such_module_anywhere"):
        assert "skipped while CI is set (a skip fails the run under CI): " in strict.stdout, strict.stdout
        assert reason in strict.stdout, (reason, strict.stdout)
    assert "1 passed" in strict.stdout and "skipped" not in strict.stdout.splitlines()[-1], strict.stdout


def test_a_module_of_its_own_virtualenv_may_skip_when_its_marker_is_deselected(tmp_path: Path) -> None:
    """`make test` deselects the lerobot marker: the lerobot module's importorskip is then not a failure under CI,
    while a run that selects it (or any other module's skip) still fails."""
    assert importlib.util.find_spec("lerobot") is None, "this case needs a virtualenv without lerobot"
    (tmp_path / "pytest.ini").write_text("[pytest]\nmarkers =\n    lerobot: own virtualenv\n")
    (tmp_path / "test_ok.py").write_text("def test_ok():\n    pass\n")
    (tmp_path / "test_policy.py").write_text(
        "import pytest\n\npytestmark = pytest.mark.lerobot\npytest.importorskip('lerobot')\n\ndef test_x():\n    pass\n"
    )
    deselected = _run(tmp_path, "1", "-m", "not lerobot")
    assert deselected.returncode == 0 and "1 passed" in deselected.stdout, deselected.stdout
    selected = _run(tmp_path, "1", "-m", "lerobot")
    assert selected.returncode == 1 and "could not import 'lerobot'" in selected.stdout, selected.stdout
    (tmp_path / "test_module.py").write_text(CASES["test_module.py"])
    other = _run(tmp_path, "1", "-m", "not lerobot")
    assert other.returncode == 1 and "no_such_module_anywhere" in other.stdout, other.stdout
