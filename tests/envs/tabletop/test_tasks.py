"""Tabletop tasks: registry, deterministic sampling, well-formed reference plans, and stage predicates.

Pure and fast: no simulator. Reference plans are also executed on a small symbolic model of the skills, and the
stage predicates must all be true at the end of that symbolic trace (and false for a wrong trace).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harnesswam.envs.tabletop.spec import (
    CONTAINER_SLOTS,
    DRAWERS,
    FAMILIES,
    OBJECT_SLOTS,
    SLOT_JITTER,
    SymbolicState,
    TaskInstance,
)
from harnesswam.envs.tabletop.tasks import TASKS, family_tasks, get_task
from harnesswam.envs.tabletop.tasks.common import estimated_steps
from harnesswam.envs.tabletop.tasks.stages import (
    AllClosed,
    AllOpened,
    Arrive,
    At,
    CountArrivals,
    Hold,
    Presses,
    Reach,
)
from harnesswam.errors import UserError
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.state.graph import TaskGraph

SEEDS = range(12)
PROFILE = CapabilityProfile.scripted_tabletop()
TASK_IDS = sorted(TASKS)


def sample(task_id: str, seed: int) -> TaskInstance:
    return get_task(task_id).sample(np.random.default_rng(seed))


# ---- registry --------------------------------------------------------------------------------------------


def test_registry_covers_the_four_families_with_enough_tasks() -> None:
    counts = {f: len(family_tasks(f)) for f in FAMILIES}
    assert counts["transfer"] >= 3 and counts["occlusion"] >= 5
    assert counts["counting"] >= 4 and counts["sequence"] >= 3
    assert len(TASKS) >= 16
    for tid, task in TASKS.items():
        assert tid == task.id and tid.startswith("tabletop/") and tid.endswith("-v0")
        assert task.name.split("-")[0] == task.family


def test_unknown_task_id_suggests_the_nearest() -> None:
    with pytest.raises(UserError, match="occlusion-search-v0"):
        get_task("tabletop/occlusion-serch-v0")
    with pytest.raises(UserError, match="unknown task family"):
        family_tasks("juggling")


# ---- sampling --------------------------------------------------------------------------------------------


def _fingerprint(inst: TaskInstance) -> str:
    return json.dumps(
        [
            dataclasses.asdict(inst.scene),
            inst.instruction,
            inst.reference_plan,
            [s.name for s in inst.stages],
            {k: str(v) for k, v in inst.params.items()},
        ],
        sort_keys=True,
    )


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_sampling_is_deterministic_per_seed_and_varies_across_seeds(task_id: str) -> None:
    prints = [_fingerprint(sample(task_id, s)) for s in SEEDS]
    assert prints == [_fingerprint(sample(task_id, s)) for s in SEEDS]
    assert len(set(prints)) >= 6, "twelve seeds should give several distinct episodes"
    assert len({sample(task_id, s).instruction for s in SEEDS}) >= 2, "instructions should be paraphrased"


def _near(xy: tuple[float, float], slots: dict[str, tuple[float, float]]) -> bool:
    return any(abs(xy[0] - x) <= SLOT_JITTER + 1e-9 and abs(xy[1] - y) <= SLOT_JITTER + 1e-9 for x, y in slots.values())


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_scenes_use_slots_with_bounded_jitter_and_distinct_objects(task_id: str) -> None:
    for seed in SEEDS:
        scene = sample(task_id, seed).scene
        ids = scene.entity_ids()
        assert len(ids) == len(set(ids))
        assert len({o.color for o in scene.objects}) == len(scene.objects), "colours tell objects apart"
        for o in scene.objects:
            assert (o.xy is not None and _near(o.xy, OBJECT_SLOTS)) or o.inside in ids
        drawer_load = [o.inside for o in scene.objects if o.inside in DRAWERS]
        assert len(drawer_load) == len(set(drawer_load)), "at most one object per drawer"
        assert all(_near(c.xy, CONTAINER_SLOTS) for c in scene.containers)


# ---- reference plans -------------------------------------------------------------------------------------


def _topological(nodes: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    by_id, done, order = {n["id"]: n for n in nodes}, set(), []
    while len(order) < len(nodes):
        ready = [n for n in nodes if n["id"] not in done and all(d in done for d in n["deps"])]
        assert ready, "reference plan has a dependency cycle"
        order.append(ready[0])
        done.add(ready[0]["id"])
    assert set(by_id) == done
    return order


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_reference_plans_are_well_formed_and_bound(task_id: str) -> None:
    for seed in SEEDS:
        inst = sample(task_id, seed)
        plan, entities = inst.reference_plan, set(inst.scene.entity_ids()) | {"table"}
        assert plan["format"] == "harnesswam.plan/v1" and plan["instruction"] == inst.instruction
        ids = [n["id"] for n in plan["nodes"]]
        assert len(ids) == len(set(ids))
        assert all(d in ids for n in plan["nodes"] for d in n["deps"])
        _topological(plan["nodes"])
        for n in plan["nodes"]:
            motor = n["kind"] == "motor"
            assert PROFILE.supports(n["op"]) if motor else (n["kind"], n["op"]) == ("cognitive", "observe")
            for role, value in n["args"].items():
                assert value in (("in", "on") if role == "relation" else entities), (n, value)
            if n["kind"] == "motor":
                PROFILE.render_prompt(n["op"], n["args"])  # every role the prompt needs is bound
        graph = TaskGraph.from_plan(plan)
        assert len(graph) == len(ids) and not graph.variables


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_step_budget_is_generous_against_the_estimated_reference_length(task_id: str) -> None:
    task = get_task(task_id)
    longest = max(estimated_steps(sample(task_id, s).reference_plan) for s in range(30))
    assert 1.5 * longest <= task.step_budget <= 4 * longest


# ---- the reference plan on a symbolic model of the skills ----------------------------------------------------


class SymbolicWorld:
    """Skill effects in symbols (what the scripted executor achieves when it succeeds), emitting one state per
    phase of a skill so that transient states (held in the gripper) are seen by the stages."""

    def __init__(self, inst: TaskInstance) -> None:
        self.loc = {o.id: o.inside or "table" for o in inst.scene.objects}
        self.drawers = {d: float(inst.scene.drawer_opening.get(d, 0.0)) for d in DRAWERS}
        self.presses, self.holding, self.step = 0, None, 0

    def state(self) -> SymbolicState:
        self.step += 1
        pos = {o: (0.5, 0.0, 0.8) for o in self.loc}
        return SymbolicState(
            self.step, pos, dict(self.loc), dict(self.drawers), self.presses, self.holding, 0.0 if self.holding else 1.0
        )

    def run(self, op: str, args: dict[str, str]) -> Iterator[SymbolicState]:
        yield self.state()
        match op:
            case "pick":
                obj = args["object"]
                assert self.holding is None, "pick with a full gripper"
                assert self.loc[obj] not in DRAWERS or self.drawers[self.loc[obj]] >= 0.5, f"{obj} is in a shut drawer"
                self.holding, self.loc[obj] = obj, "gripper"
            case "place":
                assert self.holding == args["object"], "place of an object not held"
                target = args["target"]
                assert target not in DRAWERS or self.drawers[target] >= 0.5, f"place into shut {target}"
                self.holding, self.loc[args["object"]] = None, target
            case "open" | "close":
                assert self.holding is None, f"{op} with a full gripper"
                self.drawers[args["target"]] = 1.0 if op == "open" else 0.0
            case "press":
                self.presses += 1
            case "go_home" | "observe":
                pass
        yield self.state()


def _run_plan(inst: TaskInstance, nodes: Sequence[dict[str, Any]], ordered: bool = False) -> tuple[bool, ...]:
    world = SymbolicWorld(inst)
    initial = world.state()
    values = [s.update(initial) for s in inst.stages]
    for node in nodes if ordered else _topological(nodes):
        for state in world.run(node["op"], dict(node["args"])):
            values = [s.update(state) for s in inst.stages]
    return tuple(values)


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_reference_plan_satisfies_every_stage_on_the_symbolic_model(task_id: str) -> None:
    for seed in SEEDS:
        inst = sample(task_id, seed)
        assert all(_run_plan(inst, inst.reference_plan["nodes"])), (seed, inst.instruction)


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_no_stage_holds_before_anything_is_done(task_id: str) -> None:
    for seed in SEEDS:
        inst = sample(task_id, seed)
        assert not any(_run_plan(inst, [])), inst.instruction


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_stopping_one_skill_short_fails_some_stage(task_id: str) -> None:
    for seed in SEEDS:
        inst = sample(task_id, seed)
        order = _topological(inst.reference_plan["nodes"])
        # a final drawer close may have no stage of its own; cut at the last placement or press instead
        cut = max(i for i, n in enumerate(order) if n["op"] in ("place", "press"))
        assert not all(_run_plan(inst, order[:cut], ordered=True)), (seed, inst.instruction)


def test_history_dependent_stages_are_the_majority() -> None:
    stages = [s for tid in TASK_IDS for seed in range(5) for s in sample(tid, seed).stages]
    assert sum(s.history for s in stages) / len(stages) > 0.6


def test_sequence_first_back_rejects_returning_the_wrong_object() -> None:
    inst = sample("tabletop/sequence-first-back-v0", 0)
    x, y = inst.params["first"], next(o.id for o in inst.scene.objects if o.inside == "plate")
    wrong = [
        {"id": f"m{i}", "op": op, "args": args, "deps": [f"m{i - 1}"] if i else [], "kind": "motor"}
        for i, (op, args) in enumerate(
            [
                ("pick", {"object": x}),
                ("place", {"object": x, "relation": "in", "target": "bin"}),
                ("pick", {"object": y}),
                ("place", {"object": y, "relation": "in", "target": "bin"}),
                ("pick", {"object": y}),
                ("place", {"object": y, "relation": "in", "target": "bowl"}),
            ]
        )
    ]
    assert _run_plan(inst, wrong) == (True, True, False)


def test_counting_press_overshoot_fails() -> None:
    inst = sample("tabletop/counting-press-v0", 3)
    n, nodes = inst.params["n"], inst.reference_plan["nodes"]
    extra = {"id": "extra", "op": "press", "args": {"target": "button"}, "deps": [nodes[-1]["id"]], "kind": "motor"}
    assert _run_plan(inst, nodes) == (True, True)
    assert _run_plan(inst, [*nodes, extra]) == (False, True), f"{n + 1} presses for exactly {n}"


# ---- stage predicates on hand-built state sequences -----------------------------------------------------------


def _state(
    step: int = 0,
    loc: dict[str, str] | None = None,
    presses: int = 0,
    holding: str | None = None,
    opening: dict[str, float] | None = None,
) -> SymbolicState:
    loc = loc or {"red_cube": "table"}
    return SymbolicState(
        step,
        dict.fromkeys(loc, (0.5, 0.0, 0.8)),
        loc,
        {d: (opening or {}).get(d, 0.0) for d in DRAWERS},
        presses,
        holding,
        1.0,
    )


def _feed(stage: Any, states: Sequence[SymbolicState]) -> list[bool]:
    return [stage.update(s) for s in states]


def test_exactly_n_presses_is_judged_at_the_end() -> None:
    stage = Hold("exactly 3", Presses(3), history=True)
    assert _feed(stage, [_state(i, presses=p) for i, p in enumerate([0, 1, 2])]) == [False] * 3
    assert stage.update(_state(3, presses=3)) is True
    assert stage.update(_state(4, presses=4)) is False
    assert stage.update(_state(5, presses=4)) is False, "an overshoot stays false: counts never decrease"


def test_reach_latches_and_respects_its_gate() -> None:
    in_bowl = Reach("in bowl", At("red_cube", "bowl"), history=False)
    states = [
        _state(0),
        _state(1, {"red_cube": "gripper"}, holding="red_cube"),
        _state(2, {"red_cube": "bowl"}),
        _state(3, {"red_cube": "gripper"}, holding="red_cube"),
        _state(4, {"red_cube": "table"}),
    ]
    assert _feed(in_bowl, states) == [False, False, True, True, True]
    gate = Reach("first", At("red_cube", "plate"), history=False)
    gated = Reach("then bowl", At("red_cube", "bowl"), history=True, after=gate)
    order = [_state(0, {"red_cube": "bowl"}), _state(1, {"red_cube": "plate"}), _state(2, {"red_cube": "bowl"})]
    assert [(gate.update(s), gated.update(s)) for s in order] == [(False, False), (True, False), (True, True)]


def test_held_objects_do_not_count_as_placed() -> None:
    stage = Reach("on plate", At("red_cube", "plate"), history=False)
    assert stage.update(_state(0, {"red_cube": "plate"}, holding="red_cube")) is False


def test_arrive_judges_the_condition_at_the_moment_of_arrival() -> None:
    stage = Arrive("placed after 2 presses", "red_cube", "plate", when=Presses(2), history=True)
    seq = [_state(0), _state(1, {"red_cube": "plate"}, presses=1), _state(2, {"red_cube": "plate"}, presses=2)]
    assert _feed(stage, seq) == [False, False, False], "placed too early; later presses do not make it right"
    fresh = Arrive("placed after 2 presses", "red_cube", "plate", when=Presses(2), history=True)
    seq = [_state(0, presses=2), _state(1, {"red_cube": "gripper"}, 2, "red_cube"), _state(2, {"red_cube": "plate"}, 2)]
    assert _feed(fresh, seq) == [False, False, True]
    already = Arrive("x", "red_cube", "plate", history=True)
    assert already.update(_state(0, {"red_cube": "plate"})) is False, "starting there is no arrival"


def test_count_arrivals_counts_round_trips_not_steps() -> None:
    twice = CountArrivals("twice into the bowl", "red_cube", "bowl", 2, history=True)
    locs = ["plate", "gripper", "bowl", "bowl", "bowl", "gripper", "bowl", "gripper", "plate", "gripper", "bowl"]
    held = {"gripper"}
    values = _feed(
        twice, [_state(i, {"red_cube": loc}, holding="red_cube" if loc in held else None) for i, loc in enumerate(locs)]
    )
    # lifting it out of the bowl and setting it back is no new arrival; the trip via the plate is
    assert values == [False] * 10 + [True]


def test_all_opened_remembers_drawers_seen_open() -> None:
    stage = AllOpened("all looked into", history=True)
    seq = [_state(i, opening={d: 1.0}) for i, d in enumerate(DRAWERS)]
    assert _feed(stage, seq) == [False, False, True]
    assert stage.update(_state(3)) is True, "latched after the drawers close again"
    closed = Hold("closed at the end", AllClosed(), history=False, after=stage)
    assert closed.update(_state(4)) is True and closed.update(_state(5, opening={"top_drawer": 0.3})) is False


def test_docs_task_table_lists_every_task_with_its_family_and_budget() -> None:
    table = (Path(__file__).parents[3] / "docs" / "tasks.md").read_text(encoding="utf-8")
    for task in TASKS.values():
        assert f"| `{task.id}` | {task.family} |" in table
        row = next(line for line in table.splitlines() if line.startswith(f"| `{task.id}`"))
        assert f"| {task.step_budget} |" in row, f"docs/tasks.md: budget of {task.id}"


def test_placement_words_and_entity_types_come_from_the_ontology() -> None:
    from harnesswam.envs.tabletop.spec import entity_type
    from harnesswam.envs.tabletop.tasks.common import relation
    from harnesswam.skills.ontology import EntityType

    assert {t: relation(t) for t in ("plate", "table", "bowl", "bin", "top_drawer")} == {
        "plate": "on", "table": "on", "bowl": "in", "bin": "in", "top_drawer": "in"
    }  # fmt: skip
    assert entity_type("red_cube") is EntityType.OBJECT and entity_type("button") is EntityType.BUTTON
    with pytest.raises(ValueError, match="not a placement target"):
        relation("button")
    with pytest.raises(ValueError, match="not a tabletop entity id"):
        entity_type("fridge")
    for task_id in TASKS:
        scene = get_task(task_id).sample(np.random.default_rng(0)).scene
        types = scene.entity_types()
        assert set(types) == {*scene.entity_ids(), "table"}
        assert all(entity_type(e) is t for e, t in types.items()), task_id  # the id convention holds in every task


def test_count_arrivals_counts_only_arrivals_after_its_gate() -> None:
    gate = Reach("top drawer opened", lambda s: s.is_open("top_drawer"), history=False)
    gated = CountArrivals("into the bowl once after opening", "red_cube", "bowl", 1, history=True, after=gate)
    opened = {"top_drawer": 1.0}
    held = {"red_cube": "gripper"}
    seq = [
        _state(0, {"red_cube": "plate"}),
        _state(1, held, holding="red_cube"),
        _state(2, {"red_cube": "bowl"}),  # an arrival before the gate opened: not counted
        _state(3, {"red_cube": "bowl"}, opening=opened),  # the gate opens; resting there is no arrival
        _state(4, held, holding="red_cube", opening=opened),
        _state(5, {"red_cube": "plate"}, opening=opened),
        _state(6, held, holding="red_cube", opening=opened),
        _state(7, {"red_cube": "bowl"}, opening=opened),  # the first arrival after the gate
    ]
    assert [(gate.update(s), gated.update(s)) for s in seq] == [(False, False)] * 3 + [(True, False)] * 4 + [
        (True, True)
    ]
    assert gated.count == 1
