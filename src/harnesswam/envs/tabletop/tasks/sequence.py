"""Sequential execution: later steps refer to earlier ones (RoboMemArena's sequence family)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harnesswam.envs.tabletop.spec import DRAWERS, TaskInstance
from harnesswam.envs.tabletop.tasks.common import Layout, PlanBuilder, TabletopTask, dest_word, instance, phrase
from harnesswam.envs.tabletop.tasks.stages import AllClosed, At, Hold, Reach
from harnesswam.skills.capabilities import display_name


def _first_back(rng: np.random.Generator) -> TaskInstance:
    lay = Layout(rng, containers=("bowl", "plate", "bin"))
    x, y = lay.new_object(inside="bowl"), lay.new_object(inside="plate")
    lay.new_object()
    text = phrase(lay, _FIRST_BACK, x=x, y=y)
    first = Reach(f"the {display_name(x)} is in the bin", At(x, "bin"), history=True)
    second = Reach(f"then the {display_name(y)} is in the bin", At(y, "bin"), history=True, after=first)
    back = Reach(f"the {display_name(x)} is back in the bowl", At(x, "bowl"), history=True, after=second)
    plan = PlanBuilder().move(x, "bin").move(y, "bin").move(x, "bowl")
    return instance(lay, text, [first, second, back], plan, first=x)


_FIRST_BACK = (
    "take the {x} out of the bowl and put it in the bin, then move the {y} from the plate into the bin as well; "
    "finally put the object you moved first back where it came from",
    "move the {x} from the bowl into the bin and after it the {y} from the plate; "
    "then return the first object you moved to where it was",
)


def _reveal(rng: np.random.Generator) -> TaskInstance:
    lay = Layout(rng, containers=("bin", "plate"))
    full = sorted(lay.shuffled(DRAWERS)[:2], key=DRAWERS.index)  # the order in which top-to-bottom reveals them
    found = [lay.new_object(inside=d) for d in full]
    lay.new_object()
    text = phrase(lay, _REVEAL)
    first = Reach("the first object found is in the bin", At(found[0], "bin"), history=True)
    second = Reach("then the second object found is in the bin", At(found[1], "bin"), history=True, after=first)
    stages = [
        first,
        second,
        Reach(
            "the first object found is out of the bin, on the plate", At(found[0], "plate"), history=True, after=second
        ),
        Hold("all drawers are closed at the end", AllClosed(), history=False, after=second),
    ]
    plan = PlanBuilder()
    for d in DRAWERS:
        plan.open(d).observe(d)
        if d in full:
            plan.move(found[full.index(d)], "bin")
        plan.close(d)
    plan.move(found[0], "plate")
    return instance(lay, text, stages, plan, found=tuple(found))


_REVEAL = (
    "open the drawers from top to bottom, put whatever you find inside into the bin and close each drawer again; "
    "then take the object you found first out of the bin and put it on the plate",
    "go through the drawers top to bottom, emptying each into the bin and closing it; "
    "afterwards move the first thing you found from the bin onto the plate",
)


@dataclass(frozen=True)
class Chain:
    """Each object goes where the previous one was: the plate's object into the bin, the next object onto the
    (now empty) plate, and so on; the referents are only in the history."""

    places: tuple[str, ...]  # start places of the chained objects, in the order they are moved
    templates: tuple[str, ...]

    def __call__(self, rng: np.random.Generator) -> TaskInstance:
        lay = Layout(rng, containers=("bin", *self.places))
        movers = [lay.new_object(inside=p) for p in self.places]
        z = lay.new_object()
        lay.new_object()
        text = phrase(lay, self.templates, z=z)
        targets = ["bin", *self.places]
        plan, stages = PlanBuilder(), []
        for obj, target in zip([*movers, z], targets, strict=True):
            plan.move(obj, target)
            stages.append(
                Reach(
                    f"the {display_name(obj)} is {dest_word(target)}",
                    At(obj, target),
                    history=True,
                    after=stages[-1] if stages else None,
                )
            )
        return instance(lay, text, stages, plan, chain=(*movers, z))


TASKS = (
    TabletopTask(
        "tabletop/sequence-first-back-v0",
        "sequence",
        900,
        "two objects into the bin in order, then the first one back to where it came from",
        _first_back,
    ),
    TabletopTask(
        "tabletop/sequence-reveal-v0",
        "sequence",
        2400,
        "objects revealed drawer by drawer go into the bin; the first one found comes back out",
        _reveal,
    ),
    TabletopTask(
        "tabletop/sequence-refill-v0",
        "sequence",
        700,
        "the plate's object into the bin, then a new object where that one was",
        Chain(
            ("plate",),
            (
                "put the object that is on the plate into the bin, then put the {z} where that object was",
                "clear the plate into the bin, then set the {z} where the removed object stood",
            ),
        ),
    ),
    TabletopTask(
        "tabletop/sequence-chain-v0",
        "sequence",
        1000,
        "a chain of where-it-was references: plate -> bin, bowl -> plate, new -> bowl",
        Chain(
            ("plate", "bowl"),
            (
                "move the object on the plate into the bin, then the object in the bowl to where the first one "
                "was, then the {z} to where the second one was",
                "empty the plate into the bin, move the object in the bowl to where the plate's object was, "
                "and finally the {z} to where the bowl's object was",
            ),
        ),
    ),
)
