"""Composite semantic operations: ops that expand into a fixed sequence of primitives (and cognitive ops).

An expansion is a function of the node's arguments only, so it is deterministic; whether a step of it is needed
(opening a drawer that is already open) is left to the compiler's simulation, which drops such no-ops.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

from harnesswam.skills.ontology import Param, Trait

MAX_TIMES = 50  # upper bound of a repetition count argument


@dataclass(frozen=True)
class Step:
    """One operation of an expansion."""

    op: str
    args: Mapping[str, str]
    kind: str = "motor"
    pre: tuple[str, ...] = ()  # conditions (over entity ids / ?variables) the step adds to its preconditions


@dataclass(frozen=True)
class Composite:
    """A composite op: typed roles and the expansion into steps."""

    name: str
    description: str
    params: tuple[Param, ...]  # entity roles
    expand: Callable[[Mapping[str, str]], tuple[Step, ...]]
    count_roles: tuple[str, ...] = ()  # roles whose value is a repetition count 1..50 (digits or a number word)

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(p.role for p in self.params) + self.count_roles

    def param(self, role: str) -> Param | None:
        return next((p for p in self.params if p.role == role), None)


def _transfer(a: Mapping[str, str]) -> tuple[Step, ...]:
    return (Step("pick", {"object": a["object"]}), Step("place", {"object": a["object"], "target": a["target"]}))


def _retrieve(a: Mapping[str, str]) -> tuple[Step, ...]:
    pick, place = _transfer(a)
    where = f"in({a['object']}, {a['source']})"  # taking it out of the source presumes it is there
    return (Step("open", {"target": a["source"]}), Step(pick.op, pick.args, pre=(where,)), place)


def _put_away(a: Mapping[str, str]) -> tuple[Step, ...]:
    return (Step("open", {"target": a["target"]}), *_transfer(a), Step("close", {"target": a["target"]}))


def _look_inside(a: Mapping[str, str]) -> tuple[Step, ...]:
    return (Step("open", {"target": a["target"]}), Step("observe", {"target": a["target"]}, kind="cognitive"))


def _press_times(a: Mapping[str, str]) -> tuple[Step, ...]:
    return tuple(Step("press", {"target": a["target"]}) for _ in range(int(a["times"])))


def _composites() -> dict[str, Composite]:
    obj, recv = Param("object", Trait.GRASPABLE), Param("target", Trait.RECEPTACLE)
    items = [
        Composite("transfer", "pick an object and place it in or on a target", (obj, recv), _transfer),
        Composite(
            "retrieve",
            "open a drawer, take an object out and place it at a target",
            (obj, Param("source", Trait.OPENABLE), recv),
            _retrieve,
        ),
        Composite(
            "put_away",
            "open a drawer, put an object in and close it",
            (obj, Param("target", Trait.OPENABLE)),
            _put_away,
        ),
        Composite(
            "look_inside", "open a drawer and look at what it holds", (Param("target", Trait.OPENABLE),), _look_inside
        ),
        Composite(
            "press_times",
            "press a button a number of times",
            (Param("target", Trait.PRESSABLE),),
            _press_times,
            count_roles=("times",),
        ),
    ]
    return {c.name: c for c in items}


COMPOSITES: Mapping[str, Composite] = MappingProxyType(_composites())


NUMBER_WORDS: Mapping[str, int] = MappingProxyType(
    {
        w: i + 1
        for i, w in enumerate(
            [
                "one",
                "two",
                "three",
                "four",
                "five",
                "six",
                "seven",
                "eight",
                "nine",
                "ten",
                "eleven",
                "twelve",
                "thirteen",
                "fourteen",
                "fifteen",
                "sixteen",
                "seventeen",
                "eighteen",
                "nineteen",
                "twenty",
            ]
        )
    }
)


def parse_times(value: str) -> int | None:
    """A repetition count in 1..MAX_TIMES written as decimal digits or an English word one..twenty, or None."""
    text = value.strip().lower()
    if text in NUMBER_WORDS:
        return NUMBER_WORDS[text]
    if not text.isascii() or not text.isdigit() or len(text) > 3:
        return None
    n = int(text)
    return n if 1 <= n <= MAX_TIMES else None
