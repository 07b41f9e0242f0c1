"""Occlusion: maintaining scene state that closed drawers and the opaque bin hide (RoboMemArena's occlusion family)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harnesswam.envs.tabletop.spec import DRAWERS, TaskInstance
from harnesswam.envs.tabletop.tasks.common import Layout, PlanBuilder, TabletopTask, dest_word, instance, phrase
from harnesswam.envs.tabletop.tasks.stages import All, AllClosed, AllOpened, At, AtAny, Hold, Reach
from harnesswam.skills.capabilities import display_name


@dataclass(frozen=True)
class Search:
    """Targets hidden in closed drawers: look into every drawer, close them all, then fetch the targets
    (the paper's Task 4). With one target a distractor sits in another drawer; the remaining drawer is empty."""

    destinations: tuple[str, ...]  # where each target goes; the number of targets
    templates: tuple[str, ...]

    def __call__(self, rng: np.random.Generator) -> TaskInstance:
        lay = Layout(rng, containers=("plate", "bowl"))
        drawers = lay.shuffled(DRAWERS)
        n = len(self.destinations)
        targets = [lay.new_object(inside=d) for d in drawers[:n]]
        if n == 1:
            lay.new_object(inside=drawers[1])
        lay.new_object()  # a distractor on the table
        slots = {f"t{i}": t for i, t in enumerate(targets)} | {f"d{i}": d for i, d in enumerate(self.destinations)}
        text = phrase(lay, self.templates, **slots)
        seen = AllOpened("every drawer has been looked into", history=True)
        shut = Reach("all drawers are closed again", AllClosed(), history=False, after=seen)
        stages = [seen, shut] + [
            Reach(f"the {display_name(t)} is {dest_word(d)}", At(t, d), history=True, after=shut)
            for t, d in zip(targets, self.destinations, strict=True)
        ]
        plan = PlanBuilder()
        for d in DRAWERS:
            plan.look_into(d)
        for t, d, dest in zip(targets, drawers[:n], self.destinations, strict=True):
            plan.open(d).move(t, dest).close(d)
        return instance(lay, text, stages, plan, drawers=dict(zip(targets, drawers[:n], strict=True)))


@dataclass(frozen=True)
class Stash:
    """Hide an object (in a drawer of the robot's choice, or the bin), do other work, then bring it back out."""

    hide: str  # "drawer" (any drawer, closed afterwards) or "bin"
    other_to: str  # where the interleaved object goes
    back_to: str  # where the hidden object ends up
    templates: tuple[str, ...]

    def __call__(self, rng: np.random.Generator) -> TaskInstance:
        lay = Layout(rng, containers=("plate", "bowl", "bin") if self.hide == "bin" else ("plate", "bowl"))
        a, b = lay.new_objects(2)
        lay.new_object()
        text = phrase(lay, self.templates, a=a, b=b)
        where = lay.pick(DRAWERS) if self.hide == "drawer" else "bin"
        hidden = Reach(
            f"the {display_name(a)} is hidden",
            AtAny(a, DRAWERS if self.hide == "drawer" else ("bin",)),
            history=self.hide == "bin",
        )
        stages = [hidden]
        plan = PlanBuilder()
        if self.hide == "drawer":
            plan.open(where).move(a, where).close(where)
            stages.append(Reach("the drawer is closed over it", AllClosed(), history=False, after=hidden))
        else:
            plan.move(a, where)
        other = Reach(
            f"the {display_name(b)} is {dest_word(self.other_to)}",
            At(b, self.other_to),
            history=False,
            after=stages[-1],
        )
        back = Reach(
            f"the {display_name(a)} is back out, {dest_word(self.back_to)}",
            At(a, self.back_to),
            history=True,
            after=other,
        )
        plan.move(b, self.other_to)
        if self.hide == "drawer":
            plan.open(where).move(a, self.back_to).close(where)
        else:
            plan.move(a, self.back_to)
        return instance(lay, text, [*stages, other, back], plan, hidden_in=where)


def _empty_drawer(rng: np.random.Generator) -> TaskInstance:
    lay = Layout(rng, containers=("plate",))
    drawers = lay.shuffled(DRAWERS)
    empty = drawers[0]
    for d in drawers[1:]:
        lay.new_object(inside=d)
    x = lay.new_object()
    lay.new_object()
    text = phrase(lay, _EMPTY, x=x)
    inside = Reach(f"the {display_name(x)} is in the empty drawer", At(x, empty), history=True)
    stages = [
        inside,
        Hold("every drawer is closed with it inside", All((At(x, empty), AllClosed())), history=False, after=inside),
    ]
    plan = PlanBuilder()
    for d in DRAWERS[: DRAWERS.index(empty)]:
        plan.look_into(d)
    plan.open(empty).observe(empty).move(x, empty).close(empty)
    return instance(lay, text, stages, plan, empty=empty)


_EMPTY = (
    "one of the drawers is empty: put the {x} into it and leave every drawer closed",
    "find the empty drawer, put the {x} inside and close all drawers",
    "two drawers hold something and one is empty; store the {x} in the empty one and shut the drawers",
)

TASKS = (
    TabletopTask(
        "tabletop/occlusion-search-v0",
        "occlusion",
        1900,
        "find which closed drawer holds the target, close all, then fetch it (Task 4)",
        Search(
            ("plate",),
            (
                "look inside every drawer and close them all again, then take the {t0} out and put it on the {d0}",
                "check each drawer, shut them, then fetch the {t0} from its drawer and put it on the {d0}",
                "find out which drawer holds the {t0}, close all the drawers, then put the {t0} on the {d0}",
            ),
        ),
    ),
    TabletopTask(
        "tabletop/occlusion-search-two-v0",
        "occlusion",
        2400,
        "two targets in two of three closed drawers: explore, close, fetch both from memory",
        Search(
            ("plate", "bowl"),
            (
                "check every drawer and close them again, then put the {t0} on the {d0} and the {t1} in the {d1}",
                "look into all drawers and shut them; then the {t0} goes on the {d0} and the {t1} into the {d1}",
            ),
        ),
    ),
    TabletopTask(
        "tabletop/occlusion-stash-drawer-v0",
        "occlusion",
        1800,
        "hide an object in a drawer of the robot's choice, work elsewhere, then retrieve it",
        Stash(
            "drawer",
            "bowl",
            "plate",
            (
                "put the {a} in one of the drawers and close it, put the {b} in the bowl, "
                "then take the {a} out again and put it on the plate",
                "stash the {a} in a drawer and shut it; after putting the {b} into the bowl, "
                "get the {a} back and set it on the plate",
            ),
        ),
    ),
    TabletopTask(
        "tabletop/occlusion-stash-bin-v0",
        "occlusion",
        1100,
        "hide an object in the opaque bin, work elsewhere, then retrieve it",
        Stash(
            "bin",
            "plate",
            "bowl",
            (
                "put the {a} in the bin, then the {b} on the plate, then take the {a} out of the bin "
                "and put it in the bowl",
                "drop the {a} into the bin; once the {b} is on the plate, move the {a} from the bin to the bowl",
            ),
        ),
    ),
    TabletopTask(
        "tabletop/occlusion-empty-drawer-v0",
        "occlusion",
        1500,
        "search the closed drawers for the empty one and store an object there",
        _empty_drawer,
    ),
)
