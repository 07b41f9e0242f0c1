"""Every task's reference decomposition is already canonical: it compiles with no repair and the same prompts."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from harnesswam.envs.tabletop.spec import DRAWERS, SceneSpec
from harnesswam.envs.tabletop.tasks import TASKS
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.skills.compiler import compile_plan
from harnesswam.skills.results import CompiledPlan
from harnesswam.skills.scene import SceneState


def scene_of(spec: SceneSpec) -> SceneState:
    """The true initial scene state of a sampled task instance (what a perfect belief would hold)."""
    ents: dict[str, Any] = {"table": {"type": "table"}}
    rels = []
    for c in spec.containers:
        ents[c.id] = {"type": c.kind}
    for d in DRAWERS:
        ents[d] = {"type": "drawer", "state": {"open": spec.drawer_opening.get(d, 0.0) >= 0.5}}
    for o in spec.objects:
        ents[o.id] = {"type": "object", "attributes": {"color": o.color, "shape": o.shape}}
        where = o.inside or "table"
        rel = "on" if where == "table" or ents[where]["type"] == "plate" else "in"
        rels.append({"predicate": rel, "subject": o.id, "object": where})
    if spec.button:
        ents["button"] = {"type": "button", "state": {"presses": 0}}
    return SceneState.from_json({"format": "harnesswam.scene/v1", "entities": ents, "relations": rels})


@pytest.mark.parametrize("task_id", sorted(TASKS))
def test_reference_plans_compile_without_repairs(task_id: str) -> None:
    profile = CapabilityProfile.scripted_tabletop()
    for seed in range(3):
        inst = TASKS[task_id].sample(np.random.default_rng(seed))
        result = compile_plan(inst.reference_plan, scene_of(inst.scene), profile)
        assert isinstance(result, CompiledPlan), result.violations
        assert result.repairs == ()
        raw = [n for n in inst.reference_plan["nodes"] if n["kind"] == "motor"]
        assert [n.prompt for n in result.nodes if n.kind == "motor"] == [
            profile.render_prompt(n["op"], n["args"]) for n in raw
        ]
