"""Counting: repeated actions whose count the scene does not show (RoboMemArena's counting family)."""

from __future__ import annotations

import numpy as np

from harnesswam.envs.tabletop.spec import DRAWERS, TaskInstance
from harnesswam.envs.tabletop.tasks.common import Layout, PlanBuilder, TabletopTask, instance, phrase
from harnesswam.envs.tabletop.tasks.stages import (
    AllClosed,
    AllOpened,
    Arrive,
    CountArrivals,
    CountAt,
    Hold,
    Presses,
    Reach,
)
from harnesswam.skills.capabilities import display_name

_WORDS = {1: "once", 2: "twice", 3: "three times", 4: "four times"}
_NUMBERS = {1: "one", 2: "two", 3: "three", 4: "four"}


def times(n: int) -> str:
    """1 -> "once", 2 -> "twice", 3 -> "three times"."""
    return _WORDS[n]


def _press(rng: np.random.Generator) -> TaskInstance:
    lay = Layout(rng, containers=("bowl", "plate"), button=True)
    n = int(rng.integers(2, 5))
    x = lay.new_object()
    lay.new_object()
    text = phrase(lay, _PRESS, n=times(n), x=x)
    stages = [
        Hold(f"the button was pressed exactly {n} times", Presses(n), history=True),
        Arrive(f"the {display_name(x)} went into the bowl after press {n}", x, "bowl", when=Presses(n), history=True),
    ]
    plan = PlanBuilder().press(n).move(x, "bowl")
    return instance(lay, text, stages, plan, n=n)


_PRESS = (
    "press the button exactly {n}, then put the {x} in the bowl",
    "push the button {n} - no more, no less - and afterwards place the {x} into the bowl",
    "after pressing the button {n}, move the {x} into the bowl",
)


def _interleaved(rng: np.random.Generator) -> TaskInstance:
    lay = Layout(rng, containers=("plate", "bowl"), button=True)
    m, k = (int(v) for v in rng.integers(1, 3, size=2))
    x = lay.new_object()
    lay.new_object()
    text = phrase(lay, _INTERLEAVED, m=times(m), k=times(k), x=x)
    placed = Arrive(
        f"the {display_name(x)} went onto the plate after exactly {m} presses",
        x,
        "plate",
        when=Presses(m),
        history=True,
    )
    stages = [placed, Hold(f"the button was pressed {m + k} times in all", Presses(m + k), history=True, after=placed)]
    plan = PlanBuilder().press(m).move(x, "plate").press(k)
    return instance(lay, text, stages, plan, before=m, after=k)


_INTERLEAVED = (
    "press the button {m}, put the {x} on the plate, then press the button {k} more",
    "first press the button {m}; next set the {x} on the plate; finally press the button another {k}",
)


def _bin_count(rng: np.random.Generator) -> TaskInstance:
    lay = Layout(rng, containers=("bin", "plate"))
    n = int(rng.integers(2, 4))
    cubes = tuple(lay.new_objects(n + int(rng.integers(1, 3)), shape="cube"))
    lay.new_object(shape="cylinder")
    text = phrase(lay, _BIN_COUNT, n=_NUMBERS[n])
    stages = [
        Reach(
            f"{_NUMBERS[k]} {'cubes are' if k > 1 else 'cube is'} in the bin", CountAt(cubes, "bin", k), history=k > 1
        )
        for k in range(1, n + 1)
    ]
    exact = CountAt(cubes, "bin", n, exact=True)
    stages.append(Hold(f"exactly {_NUMBERS[n]} cubes are in the bin", exact, history=True, after=stages[-1]))
    chosen = lay.shuffled(cubes)[:n]
    plan = PlanBuilder()
    for c in chosen:
        plan.move(c, "bin")
    return instance(lay, text, stages, plan, n=n, cubes=cubes)


_BIN_COUNT = (
    "put exactly {n} of the cubes into the bin",
    "drop {n} cubes, no more, into the bin",
    "move {n} of the cubes into the bin and leave the rest",
)


def _drawers(rng: np.random.Generator) -> TaskInstance:
    lay = Layout(rng, containers=("plate",), button=True)
    full = lay.shuffled(DRAWERS)[: int(rng.integers(1, 4))]
    for d in full:
        lay.new_object(inside=d)
    lay.new_objects(2)
    text = phrase(lay, _DRAWERS)
    seen = AllOpened("every drawer has been looked into", history=True)
    stages = [
        seen,
        Hold(f"the button was pressed {len(full)} times", Presses(len(full)), history=True),
        Hold("all drawers are closed at the end", AllClosed(), history=False, after=seen),
    ]
    plan = PlanBuilder()
    for d in DRAWERS:
        plan.look_into(d)
    plan.press(len(full))
    return instance(lay, text, stages, plan, occupied=tuple(d for d in DRAWERS if d in full))


_DRAWERS = (
    "press the button once for every drawer that has something in it, and leave the drawers closed",
    "count the drawers that are not empty and press the button that many times; close every drawer you open",
)


def _cycles(rng: np.random.Generator) -> TaskInstance:
    lay = Layout(rng, containers=("plate", "bowl"))
    n = int(rng.integers(2, 4))
    x = lay.new_object(inside="plate")
    lay.new_objects(2)
    text = phrase(lay, _CYCLES, x=x, n=times(n))
    stages = [
        CountArrivals(f"the {display_name(x)} went into the bowl {times(k)}", x, "bowl", k, history=k > 1)
        for k in range(1, n + 1)
    ]
    stages.append(
        Arrive(
            f"the {display_name(x)} is back on the plate after the last trip",
            x,
            "plate",
            history=True,
            after=stages[-1],
        )
    )
    plan = PlanBuilder()
    for _ in range(n):
        plan.move(x, "bowl").move(x, "plate")
    return instance(lay, text, stages, plan, n=n)


_CYCLES = (
    "move the {x} from the plate into the bowl and back again, {n}",
    "{n}: carry the {x} from the plate to the bowl and return it to the plate",
    "do this {n}: put the {x} in the bowl, then put it back on the plate",
)

TASKS = (
    TabletopTask(
        "tabletop/counting-press-v0",
        "counting",
        1000,
        "press the button exactly N times (N in 2-4), then move an object",
        _press,
    ),
    TabletopTask(
        "tabletop/counting-press-interleaved-v0",
        "counting",
        1000,
        "M presses, an interleaved transfer, K more presses; counts judged at the placement and the end",
        _interleaved,
    ),
    TabletopTask(
        "tabletop/counting-bin-v0",
        "counting",
        1000,
        "put exactly N cubes (N in 2-3) into the opaque bin out of N+1 or N+2",
        _bin_count,
    ),
    TabletopTask(
        "tabletop/counting-drawers-v0",
        "counting",
        1500,
        "press once per non-empty drawer: explore, remember, count",
        _drawers,
    ),
    TabletopTask(
        "tabletop/counting-cycles-v0",
        "counting",
        1900,
        "carry an object plate -> bowl -> plate N times (N in 2-3); the scene looks the same each round",
        _cycles,
    ),
)
