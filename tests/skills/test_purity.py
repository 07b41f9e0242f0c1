"""The pure core imports no heavy or network dependency: the compiler, lexicon and diagnostics load without them."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("numpy", "torch", "mujoco", "httpx", "websockets")
PURE = ("harnesswam.skills.compiler", "harnesswam.skills.lexicon", "harnesswam.eval.diagnostics")


@pytest.mark.parametrize("module", PURE)
def test_pure_modules_import_no_heavy_dependency(module: str) -> None:
    code = (
        f"import importlib, json, sys; importlib.import_module({module!r}); "
        f"print(json.dumps(sorted(m for m in {list(HEAVY)!r} if m in sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert json.loads(out.stdout) == [], f"importing {module} loads {out.stdout.strip()}"
