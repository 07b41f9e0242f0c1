"""The example plans, scenes and reference decompositions shipped as package data (``skills/examples/``).

``NAME.json`` is a raw plan, ``NAME.scene.json`` its scene and, where present, ``NAME.reference.json`` a
reference decomposition. They are read through importlib.resources, so they work from any installation.
"""

from __future__ import annotations

from importlib import resources
from importlib.resources.abc import Traversable
from typing import Any

from harnesswam.errors import UserError

KINDS = ("plan", "scene", "reference")


def examples_dir() -> Traversable:
    """The directory of the shipped examples."""
    return resources.files("harnesswam.skills").joinpath("examples")


def example_names() -> list[str]:
    """Names of the shipped example plans."""
    return sorted(p.name[: -len(".json")] for p in examples_dir().iterdir() if p.name.count(".") == 1)


def example_file(name: str, kind: str = "plan") -> Traversable:
    """The file of one example: its plan, scene or reference; UserError naming the available ones."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    file = examples_dir().joinpath(f"{name}.json" if kind == "plan" else f"{name}.{kind}.json")
    if not file.is_file():
        raise UserError(f"no example {name!r} with a {kind} file; available: {example_names()}")
    return file


def load_example(name: str, kind: str = "plan") -> Any:
    """The parsed JSON of one example file."""
    from harnesswam.skills.jsonio import parse_json

    return parse_json(example_file(name, kind).read_text(encoding="utf-8"), f"example {name} ({kind})")
