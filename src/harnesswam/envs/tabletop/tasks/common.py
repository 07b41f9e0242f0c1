"""Shared pieces of every tabletop task: the task record, a seeded layout sampler, a reference-plan builder."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harnesswam.envs.tabletop.spec import (
    COLORS,
    CONTAINER_SLOTS,
    FAMILIES,
    OBJECT_SLOTS,
    SHAPES,
    SLOT_JITTER,
    ContainerSpec,
    ObjectSpec,
    SceneSpec,
    Stage,
    TaskInstance,
    entity_type,
)
from harnesswam.skills.capabilities import display_name
from harnesswam.skills.ontology import relation_for
from harnesswam.skills.schema import PLAN_FORMAT

# Mean control steps per skill of the scripted executor (measured over the reference rollouts of every task,
# seeds 0-4, failures off); used to sanity-check budgets, never to score anything.
SKILL_STEPS: Mapping[str, int] = {"go_home": 50, "pick": 80, "place": 80, "open": 105, "close": 95, "press": 90}


def relation(target: str) -> str:
    """The spatial word of a placement target, from the ontology: "in" for bowl/bin/drawers, "on" for plates and
    the table."""
    word = relation_for(entity_type(target))
    if word is None:
        raise ValueError(f"{target!r} is not a placement target")
    return word


def dest_word(place: str) -> str:
    """ "on the plate", "in the bowl"."""
    return f"{relation(place)} the {display_name(place)}"


@dataclass(frozen=True)
class TabletopTask:
    """A versioned tabletop task (implements `spec.TaskDef`). The id never changes meaning; new behaviour is
    a new version."""

    id: str  # "tabletop/<name>-v<k>"
    family: str  # one of spec.FAMILIES
    step_budget: int  # control steps (20 Hz) for the whole episode
    summary: str  # what the task tests, one line (docs/tasks.md)
    builder: Callable[[np.random.Generator], TaskInstance] = field(repr=False)

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ValueError(f"task {self.id!r}: unknown family {self.family!r}")

    @property
    def name(self) -> str:
        """The id without prefix and version: "tabletop/occlusion-search-v0" -> "occlusion-search"."""
        return self.id.split("/", 1)[1].rsplit("-v", 1)[0]

    def sample(self, rng: np.random.Generator) -> TaskInstance:
        """One episode; the same generator state gives the same episode."""
        return self.builder(rng)


# ---- layout sampling ------------------------------------------------------------------------------------


def _jitter(rng: np.random.Generator, xy: tuple[float, float]) -> tuple[float, float]:
    dx, dy = rng.uniform(-SLOT_JITTER, SLOT_JITTER, size=2)
    return (round(xy[0] + float(dx), 4), round(xy[1] + float(dy), 4))


class Layout:
    """Draws distinct objects and free slots for one scene from a generator; `scene()` freezes the result."""

    def __init__(self, rng: np.random.Generator, containers: Sequence[str] = (), button: bool = False) -> None:
        self.rng = rng
        self._colors = [str(c) for c in rng.permutation(list(COLORS))]
        self._slots = [str(s) for s in rng.permutation(list(OBJECT_SLOTS))]
        slots = [str(s) for s in rng.permutation(list(CONTAINER_SLOTS))]
        if len(containers) > len(slots):
            raise ValueError(f"at most {len(slots)} containers fit on the table")
        chosen = zip(containers, slots[: len(containers)], strict=True)
        self.containers = tuple(ContainerSpec(c, c, _jitter(rng, CONTAINER_SLOTS[s])) for c, s in chosen)
        self.button = button
        self.objects: list[ObjectSpec] = []

    def new_object(self, inside: str | None = None, shape: str | None = None) -> str:
        """Add an object of a fresh colour, on a free table slot or `inside` a container/drawer; return its id."""
        color = self._colors.pop()
        shape = shape or str(self.rng.choice(SHAPES))
        oid = f"{color}_{shape}"
        xy = None if inside else _jitter(self.rng, OBJECT_SLOTS[self._slots.pop()])
        self.objects.append(ObjectSpec(oid, color, shape, xy=xy, inside=inside))
        return oid

    def new_objects(self, n: int, inside: str | None = None, shape: str | None = None) -> list[str]:
        """`n` objects, see `new_object`."""
        return [self.new_object(inside, shape) for _ in range(n)]

    def scene(self) -> SceneSpec:
        return SceneSpec(objects=tuple(self.objects), containers=self.containers, button=self.button)

    def pick(self, options: Sequence[Any]) -> Any:
        """One element of `options`, uniformly."""
        return options[int(self.rng.integers(len(options)))]

    def shuffled(self, options: Sequence[Any]) -> list[Any]:
        return [options[i] for i in self.rng.permutation(len(options))]


def names(ids: Sequence[str]) -> str:
    """ "the red cube, the blue cylinder and the green cube"."""
    parts = [f"the {display_name(i)}" for i in ids]
    return parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]


def phrase(layout: Layout, templates: Sequence[str], **slots: Any) -> str:
    """Fill one of the paraphrase `templates` (chosen by the layout's generator) with `slots`."""
    words = {k: display_name(v) if isinstance(v, str) else v for k, v in slots.items()}
    text = layout.pick(templates).format(**words)
    return text[0].upper() + text[1:]


# ---- reference plans --------------------------------------------------------------------------------------


class PlanBuilder:
    """Builds a fully bound reference decomposition as a chain: every node depends on the previous one."""

    def __init__(self) -> None:
        self.nodes: list[dict[str, Any]] = []

    def _add(self, op: str, args: dict[str, str], kind: str = "motor", **extra: Any) -> PlanBuilder:
        deps = [self.nodes[-1]["id"]] if self.nodes else []
        node = {"id": f"n{len(self.nodes) + 1}", "op": op, "args": args, "deps": deps, "kind": kind}
        self.nodes.append(node | {k: v for k, v in extra.items() if v})
        return self

    def go_home(self) -> PlanBuilder:
        return self._add("go_home", {})

    def pick(self, obj: str) -> PlanBuilder:
        return self._add("pick", {"object": obj}, pre=["free_gripper()"], eff=[f"holding({obj})"])

    def place(self, obj: str, target: str) -> PlanBuilder:
        rel = relation(target)
        return self._add(
            "place",
            {"object": obj, "relation": rel, "target": target},
            pre=[f"holding({obj})"],
            eff=[f"{rel}({obj}, {target})"],
        )

    def move(self, obj: str, target: str) -> PlanBuilder:
        """pick then place."""
        return self.pick(obj).place(obj, target)

    def open(self, drawer: str) -> PlanBuilder:
        return self._add("open", {"target": drawer}, eff=[f"open({drawer})"])

    def close(self, drawer: str) -> PlanBuilder:
        return self._add("close", {"target": drawer}, eff=[f"closed({drawer})"])

    def press(self, times: int = 1) -> PlanBuilder:
        for _ in range(times):
            self._add("press", {"target": "button"})
        return self

    def observe(self, target: str) -> PlanBuilder:
        """A cognitive look at `target` (no control steps)."""
        return self._add("observe", {"target": target}, kind="cognitive")

    def look_into(self, drawer: str, close: bool = True) -> PlanBuilder:
        """open, observe and (by default) close a drawer."""
        self.open(drawer).observe(drawer)
        return self.close(drawer) if close else self

    def build(self, instruction: str) -> dict[str, Any]:
        return {"format": PLAN_FORMAT, "instruction": instruction, "variables": [], "nodes": list(self.nodes)}


def estimated_steps(plan: Mapping[str, Any]) -> int:
    """A rough control-step length of a reference plan from SKILL_STEPS (cognitive nodes take none)."""
    return sum(SKILL_STEPS.get(n["op"], 0) for n in plan["nodes"] if n["kind"] == "motor")


def instance(layout: Layout, text: str, stages: Sequence[Stage], plan: PlanBuilder, **params: Any) -> TaskInstance:
    """Freeze a sampled episode."""
    return TaskInstance(
        scene=layout.scene(), instruction=text, stages=tuple(stages), reference_plan=plan.build(text), params=params
    )
