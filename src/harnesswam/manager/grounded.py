"""An instruction reader that grounds its noun phrases in the names perception gives the scene's entities.

`manager.instructions` reads the tabletop suite's instructions, whose entity ids are their words (``red_cube``).
In scenes whose entities are named otherwise (LIBERO: ``porcelain_mug`` is "the white mug", two plates are "the
left plate" and "the right plate"), the perceiver reports each entity's name and where it is across the agent view
(`perception.types.EntityLabel`: ``name`` and ``image_x`` facts in the belief). `parse_grounded(text)` reads the
instruction into clauses; `GroundedInstruction.plan(belief)` resolves every noun phrase against the belief's
entities and writes the ``harnesswam.plan/v1`` document in the open vocabulary (``put`` composites, whose grasp
the compiler inserts; ``pick``, ``open``, ``close``):

| clause | nodes |
|---|---|
| put / place / move / set (both) X (and Y) in / into / inside / on / onto T | ``put`` X to T (and Y) |
| pick up X | ``pick`` X |
| place it / them in T (after a pick) | ``put`` the picked object(s) to T |
| open / close / shut T (``it``: the last target) | ``open`` / ``close`` T |

Clauses are split at ``and`` before a verb, ``then``, commas and semicolons. A noun phrase is matched, after its
article and ``both``, to the entity whose name it is (a plural, "both moka pots", to every entity of that name);
"the left X" / "the right X" picks among the entities named X by their place across the agent view (left is the
image's left); "the bottom drawer of the cabinet" is matched without its "of ..." part when the whole is no name.
Anything else is a `Refusal` naming the clause or phrase (a relation the ontology has no word for, "to the right
of the plate"; an ambiguous "the plate" among two; a name no entity has), never a guess. The goals are where each
object ends up, and the state of each opened or closed target.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from harnesswam.manager._plan_writer import Goal
from harnesswam.manager.perception.types import IMAGE_X, NAME
from harnesswam.manager.reasoners.base import Refusal
from harnesswam.state.belief import SceneBelief
from harnesswam.state.graph import PLAN_FORMAT

MAX_INSTRUCTION = 2000

_VERB = r"put|place|move|set|stack|pick|open|close|shut|turn|push|pull"
_SPLIT = re.compile(rf"\s*[;,]\s*(?:and\s+)?(?:then\s+)?|\s+(?:and\s+)?then\s+|\s+and\s+(?=(?:{_VERB})\b)")
_PUT = re.compile(
    r"^(?:put|place|move|set|stack) (?:both )?(?P<objs>.+?) "
    r"(?P<rel>into|inside|in|onto|on top of|on) (?P<target>.+)$"
)
_PICK = re.compile(r"^pick up (?P<objs>.+)$|^pick (?P<objs2>.+) up$")
_ARTICULATE = re.compile(r"^(?P<verb>open|close|shut) (?P<target>.+)$")
_RELATION_WORDS = re.compile(r"\b(?:to the (?:left|right) of|next to|in front of|behind|beside|near)\b")
_SIDES = {"left": (min, "leftmost"), "right": (max, "rightmost")}  # chooser over image_x
_PRONOUNS = ("it", "them")


class Unreadable(ValueError):
    """A clause or phrase the reader cannot ground (becomes a `Refusal`)."""


@dataclass(frozen=True)
class _Clause:
    op: str  # "put" | "pick" | "open" | "close"
    objects: tuple[str, ...]  # noun phrases (or a pronoun)
    target: str = ""  # noun phrase (or a pronoun)


@dataclass(frozen=True)
class GroundedInstruction:
    """An instruction read into clauses; `plan(belief)` grounds them and writes the raw plan."""

    text: str
    clauses: tuple[str, ...]
    _steps: tuple[_Clause, ...]
    objects: tuple[str, ...] = ()  # the phrases are grounded against the belief, not known in advance

    def plan(self, belief: SceneBelief | None = None, prefix: str = "") -> dict[str, Any] | Refusal:
        """The raw plan for the belief (node ids start with `prefix`), or a `Refusal` naming what did not ground."""
        try:
            nodes, _ = self._write(belief or SceneBelief(), prefix)
        except Unreadable as exc:
            return Refusal(f"no plan for {self.text!r}: {exc}")
        return {"format": PLAN_FORMAT, "instruction": self.text, "variables": [], "nodes": nodes}

    def goals(self, belief: SceneBelief | None = None) -> tuple[Goal, ...]:
        """Where each object ends up and the state of each opened or closed target (ValueError when a phrase
        does not ground)."""
        try:
            return self._write(belief or SceneBelief(), "")[1]
        except Unreadable as exc:
            raise ValueError(str(exc)) from None

    def _write(self, belief: SceneBelief, prefix: str) -> tuple[list[dict[str, Any]], tuple[Goal, ...]]:
        names = _Names(belief)
        nodes: list[dict[str, Any]] = []
        final: dict[str, str] = {}
        states: dict[str, str] = {}
        held: tuple[str, ...] = ()
        last_objects: tuple[str, ...] = ()
        last_target = ""

        def node(op: str, args: dict[str, str]) -> None:
            deps = [nodes[-1]["id"]] if nodes else []
            nodes.append({"id": f"{prefix}n{len(nodes) + 1}", "op": op, "args": args, "deps": deps, "kind": "motor"})

        for clause in self._steps:
            if clause.op in ("open", "close"):
                target = last_target if clause.target in _PRONOUNS else names.one(clause.target)
                if not target:
                    raise Unreadable(f"{clause.op} {clause.target!r}: nothing named before it")
                node(clause.op, {"target": target})
                states[target] = clause.op
                last_target = target
                continue
            if clause.objects and clause.objects[0] in _PRONOUNS:
                objects = held or last_objects
                if not objects:
                    raise Unreadable(f"{clause.objects[0]!r} refers to no object named before it")
            else:
                objects = tuple(o for phrase in clause.objects for o in names.some(phrase))
            if clause.op == "pick":
                for obj in objects:
                    node("pick", {"object": obj})
                held = last_objects = objects
                continue
            target = names.one(clause.target)
            for obj in objects:
                if obj == target:
                    raise Unreadable(f"{obj} cannot be put {clause.target!r}: it is the target itself")
                node("put", {"object": obj, "target": target})
                final.pop(obj, None)
                final[obj] = target
            held, last_objects, last_target = (), objects, target
        goals = [Goal("at", obj, place) for obj, place in final.items()]
        goals += [Goal("closed" if state == "close" else "open", target) for target, state in states.items()]
        return nodes, tuple(goals)


def parse_grounded(text: str) -> GroundedInstruction | Refusal:
    """Read `text` into clauses (module docstring); a clause of no known form is a `Refusal` naming it."""
    if not isinstance(text, str) or not text.strip():
        return Refusal("the instruction is empty")
    if len(text) > MAX_INSTRUCTION:
        return Refusal(f"the instruction is {len(text)} characters long; at most {MAX_INSTRUCTION} are read")
    norm = re.sub(r"\s+", " ", text.strip().lower()).rstrip(".!")
    clauses = tuple(c.strip() for c in _SPLIT.split(norm) if c and c.strip())
    steps: list[_Clause] = []
    for clause in clauses:
        step = _clause(clause)
        if step is None:
            return Refusal(f"no plan for {text!r}: the clause {clause!r} is of no form the reader knows")
        steps.append(step)
    return GroundedInstruction(text, clauses, tuple(steps))


def _clause(clause: str) -> _Clause | None:
    if _RELATION_WORDS.search(clause):
        return None  # a spatial relation to an entity, not a place the ontology has
    if m := _PUT.match(clause):
        return _Clause("put", _phrases(m.group("objs")), m.group("target"))
    if m := _PICK.match(clause):
        return _Clause("pick", _phrases(m.group("objs") or m.group("objs2")))
    if m := _ARTICULATE.match(clause):
        return _Clause("close" if m.group("verb") in ("close", "shut") else "open", (), m.group("target"))
    return None


def _phrases(text: str) -> tuple[str, ...]:
    """``the a and the b`` / ``the a, the b and the c`` -> the noun phrases."""
    return tuple(p.strip() for p in re.split(r",\s*(?:and\s+)?|\s+and\s+(?=the\b|a\b|both\b)", text) if p.strip())


class _Names:
    """The belief's entities by the names perception gave them (and by their ids' words)."""

    def __init__(self, belief: SceneBelief) -> None:
        self.by_name: dict[str, list[str]] = {}
        self.x: dict[str, float] = {}
        for entity in belief.entities():
            if belief.get(entity, "type") is None:
                continue
            name = belief.value(entity, NAME)
            words = {entity.replace("_", " ")} | ({str(name).lower()} if isinstance(name, str) else set())
            for w in words:
                self.by_name.setdefault(w, []).append(entity)
            x = belief.value(entity, IMAGE_X)
            if isinstance(x, (int, float)) and not isinstance(x, bool):
                self.x[entity] = float(x)

    def some(self, phrase: str) -> tuple[str, ...]:
        """Every entity a phrase names: one, or all of a plural ("both moka pots")."""
        words = _bare(phrase)
        if words in self.by_name and len(self.by_name[words]) == 1:
            return (self.by_name[words][0],)
        if words.endswith("s") and words[:-1] in self.by_name and words not in self.by_name:
            return tuple(sorted(self.by_name[words[:-1]]))
        return (self.one(phrase),)

    def one(self, phrase: str) -> str:
        """The one entity a phrase names (Unreadable when none or several)."""
        words = _bare(phrase)
        for candidate in (words, words.split(" of ")[0]):
            found = self.by_name.get(candidate, [])
            if len(found) == 1:
                return found[0]
            if len(found) > 1:
                raise Unreadable(f"{phrase!r} is ambiguous: {', '.join(sorted(found))} are all {candidate!r}")
            side, _, rest = candidate.partition(" ")
            if side in _SIDES and rest in self.by_name:
                pick, _ = _SIDES[side]
                options = self.by_name[rest]
                if len(options) < 2 or any(o not in self.x for o in options):
                    raise Unreadable(f"{phrase!r}: no {rest!r} can be told {side} of another")
                return pick(options, key=lambda o: self.x[o])
        raise Unreadable(f"no entity in the scene is named {phrase!r}")


def _bare(phrase: str) -> str:
    words = phrase.strip()
    for article in ("both the ", "both ", "the ", "a ", "an "):
        if words.startswith(article):
            words = words[len(article) :]
            break
    return words
