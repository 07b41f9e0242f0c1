"""The arrows between packages go one way: `harnesswam.wam` (the protocol and env-independent backends, the learned
WAM in `wam/learned` included) never imports an env; the env-specific executor lives under `harnesswam.envs`. The
learned policy reads observations only: no module of it names the privileged handle or simulator state."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import harnesswam.wam

WAM_DIR = Path(harnesswam.wam.__file__).parent


def _imports(path: Path) -> set[str]:
    """Every module an `import` or `from ... import` statement of `path` names (relative ones resolved)."""
    package = "harnesswam." + ".".join(path.relative_to(WAM_DIR.parent).with_suffix("").parts[:-1])
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{parent}.{base}" if base else parent
            found |= {base} | {f"{base}.{alias.name}" for alias in node.names}
    return found


def _module(path: Path) -> str:
    parts = path.relative_to(WAM_DIR.parent).with_suffix("").parts
    return "harnesswam." + ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


PRIVILEGED_NAMES = {"privileged", "symbolic_state", "physics", "world_state", "judge", "stage_status", "mujoco"}


def test_the_learned_wam_names_no_simulator_state() -> None:
    modules = sorted((WAM_DIR / "learned").rglob("*.py"))
    assert len(modules) >= 5, modules
    for path in modules:
        tree = ast.parse(path.read_text(encoding="utf-8"))
        names = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
        names |= {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)} | _imports(path)
        found = sorted(n for n in names if n.split(".")[-1] in PRIVILEGED_NAMES or n.startswith("mujoco"))
        assert not found, (path.name, found)


def test_no_module_under_wam_imports_an_env() -> None:
    modules = sorted(WAM_DIR.rglob("*.py"))
    assert modules, WAM_DIR
    offenders = {
        str(p.relative_to(WAM_DIR)): sorted(m for m in _imports(p) if m.startswith("harnesswam.envs")) for p in modules
    }
    assert not {k: v for k, v in offenders.items() if v}


def test_importing_every_wam_module_loads_no_env_in_a_fresh_interpreter() -> None:
    names = [_module(p) for p in sorted(WAM_DIR.rglob("*.py"))]
    assert "harnesswam.wam.learned.policy" in names
    code = (
        "import importlib, sys\n"
        f"for name in {names!r}: importlib.import_module(name)\n"
        "print(sorted(m for m in sys.modules if m.startswith('harnesswam.envs')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
