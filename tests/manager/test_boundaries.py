"""Privileged state never reaches the Task Manager: `harnesswam.manager` loads no env or simulator, names none."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

MANAGER = Path(__file__).resolve().parents[2] / "src" / "harnesswam" / "manager"
FORBIDDEN_MODULES = ("harnesswam.envs", "mujoco", "torch", "gymnasium")
FORBIDDEN_WORDS = ("harnesswam.envs", "physics", "symbolic_state")


def test_importing_every_manager_module_loads_no_env_or_simulator() -> None:
    code = (
        "import importlib, json, pkgutil, sys; import harnesswam.manager as m; "
        "names = sorted(i.name for i in pkgutil.walk_packages(m.__path__, 'harnesswam.manager.')); "
        "[importlib.import_module(n) for n in names]; "
        f"bad = sorted(k for k in sys.modules if any(k == f or k.startswith(f + '.') for f in {FORBIDDEN_MODULES!r})); "
        "print(json.dumps({'modules': names, 'loaded': bad}))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    report = json.loads(out.stdout)
    assert {"harnesswam.manager.schema", "harnesswam.manager.context", "harnesswam.manager.protocol"} <= set(
        report["modules"]
    )
    assert report["loaded"] == [], f"importing harnesswam.manager loads {report['loaded']}"


@pytest.mark.parametrize("path", sorted(MANAGER.rglob("*.py")), ids=lambda p: str(p.relative_to(MANAGER)))
def test_no_manager_file_names_the_env_or_simulator_state(path: Path) -> None:
    text = path.read_text(encoding="utf-8")
    assert not [w for w in FORBIDDEN_WORDS if w in text], f"{path} mentions {[w for w in FORBIDDEN_WORDS if w in text]}"
