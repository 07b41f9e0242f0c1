"""Shared builders for the skills tests: the example scene and small raw plans."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from harnesswam.skills.example_data import examples_dir
from harnesswam.skills.scene import SceneState

EXAMPLES = Path(str(examples_dir()))  # the shipped package data


@pytest.fixture
def scene_json() -> dict[str, Any]:
    """The example scene: red_cube in the closed top_drawer, blue_cylinder on the table, bottom_drawer unknown."""
    return copy.deepcopy(json.loads((EXAMPLES / "drawer_to_plate.scene.json").read_text()))


@pytest.fixture
def scene(scene_json: dict[str, Any]) -> SceneState:
    return SceneState.from_json(scene_json)


def node(nid: str, op: str, deps: tuple[str, ...] = (), kind: str = "motor", **extra: Any) -> dict[str, Any]:
    """One raw-plan node; `args` defaults to {}."""
    return {"id": nid, "op": op, "args": extra.pop("args", {}), "deps": list(deps), "kind": kind, **extra}


def plan(*nodes: dict[str, Any], variables: tuple[dict[str, Any], ...] = ()) -> dict[str, Any]:
    """A raw plan document of the given nodes."""
    return {"format": "harnesswam.plan/v1", "instruction": "test", "variables": list(variables), "nodes": list(nodes)}
