"""Multi-object transfer: persistent tracking of completed operations (RoboMemArena's transferring family)."""

from __future__ import annotations

import numpy as np

from harnesswam.envs.tabletop.spec import TaskInstance
from harnesswam.envs.tabletop.tasks.common import Layout, PlanBuilder, TabletopTask, instance, names, phrase
from harnesswam.envs.tabletop.tasks.stages import At, Elsewhere, Reach

_BIN = (
    "put {objs} into the bin one at a time",
    "one by one, drop {objs} into the bin",
    "move {objs} into the bin, one object at a time",
)
_SWAP = (
    "swap the {a} on the plate and the {b} in the bowl",
    "exchange the two objects: the {a} goes into the bowl and the {b} onto the plate",
    "the {a} is on the plate and the {b} is in the bowl; swap their places",
)
_RESTORE = (
    "put the {a} and the {b} into the bin, then take the {a} back out and put it on the plate",
    "drop the {a} and then the {b} into the bin; afterwards fish the {a} out again and set it on the plate",
    "move the {a} and the {b} into the bin, then return the {a} from the bin onto the plate",
)


def _bin(rng: np.random.Generator) -> TaskInstance:
    lay = Layout(rng, containers=("bin", "plate"))
    objs = lay.new_objects(3)
    lay.new_object()  # distractor that stays on the table
    text = phrase(lay, _BIN, objs=names(objs))
    stages = [Reach(f"the {o.replace('_', ' ')} is in the bin", At(o, "bin"), history=True) for o in objs]
    plan = PlanBuilder()
    for o in objs:
        plan.move(o, "bin")
    return instance(lay, text, stages, plan, order=objs)


def _swap(rng: np.random.Generator) -> TaskInstance:
    lay = Layout(rng, containers=("plate", "bowl"))
    a, b = lay.new_object(inside="plate"), lay.new_object(inside="bowl")
    lay.new_object()
    text = phrase(lay, _SWAP, a=a, b=b)
    off = Reach("the first object is off the plate", Elsewhere(a, "plate"), history=False)
    stages = [
        off,
        Reach("the second object is on the plate", At(b, "plate"), history=False, after=off),
        Reach("the first object is in the bowl", At(a, "bowl"), history=True),
    ]
    plan = PlanBuilder().move(a, "table").move(b, "plate").move(a, "bowl")
    return instance(lay, text, stages, plan, plate_object=a, bowl_object=b)


def _restore(rng: np.random.Generator) -> TaskInstance:
    lay = Layout(rng, containers=("bin", "plate"))
    a, b = lay.new_objects(2)
    lay.new_object()
    text = phrase(lay, _RESTORE, a=a, b=b)
    both = Reach("the second object is in the bin", At(b, "bin"), history=True)
    stages = [
        Reach("the first object is in the bin", At(a, "bin"), history=True),
        both,
        Reach("the first object is back out, on the plate", At(a, "plate"), history=True, after=both),
    ]
    plan = PlanBuilder().move(a, "bin").move(b, "bin").move(a, "plate")
    return instance(lay, text, stages, plan, returned=a)


TASKS = (
    TabletopTask(
        "tabletop/transfer-bin-v0",
        "transfer",
        900,
        "three objects into the opaque bin; completed transfers are hidden",
        _bin,
    ),
    TabletopTask(
        "tabletop/transfer-swap-v0",
        "transfer",
        900,
        "swap the plate and bowl objects through a buffer spot on the table",
        _swap,
    ),
    TabletopTask(
        "tabletop/transfer-restore-v0",
        "transfer",
        900,
        "two objects into the bin, then the first one back out onto the plate",
        _restore,
    ),
)
