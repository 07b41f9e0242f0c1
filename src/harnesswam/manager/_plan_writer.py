"""The plan writer of the instruction parser: the raw plan's nodes and variables, and what the parser tracks while
writing them (where each object is, where it came from, what was moved and found first, which drawers are open).

`manager.instructions` reads the clauses; each clause calls this writer. Node ids are ``<prefix>n<k>``, each node
depends on the one before, so the plan order is the order of the instruction.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from harnesswam.skills.ontology import EntityType
from harnesswam.skills.scene import SceneState
from harnesswam.state.belief import SceneBelief
from harnesswam.state.graph import PLAN_FORMAT

DRAWERS = ("top_drawer", "middle_drawer", "bottom_drawer")


@dataclass(frozen=True)
class Goal:
    """One goal condition of an instruction, checked by `verify_goal`."""

    kind: str  # "at" | "closed" (every drawer) | "presses" (exactly `number`) | "count_at" | "presses_per_full"
    subject: str = ""  # object id or ?variable ("at")
    place: str = ""  # place id or ?variable ("at", "count_at")
    number: int = 0  # presses or objects ("presses", "count_at")
    shape: str = ""  # "count_at": the shape counted


class PlanWriter:
    """The plan being written and what the parser tracks while writing it (places, origins, order)."""

    def __init__(self, belief: SceneBelief, prefix: str) -> None:
        scene = SceneState.from_belief(belief)
        self.prefix = prefix
        self.nodes: list[dict[str, Any]] = []
        self.variables: dict[str, dict[str, str]] = {}
        self.place: dict[str, str] = {r.subject: r.object for r in scene.relations}
        self.objects = set(scene.of_type(EntityType.OBJECT))
        self.contents = explored_contents(belief)  # drawer -> objects seen in it, for drawers seen open
        self.origin: dict[str, str] = {}
        self.moved: list[str] = []
        self.found: list[str] = []
        self.open: set[str] = {d for d in DRAWERS if (e := scene.entity(d)) is not None and e.state.get("open")}
        self.used_drawers = False
        self.explored = False
        self.counted = False
        self.presses = 0
        self.per_full = False
        self.count_goal: Goal | None = None
        self.it: str | None = None  # the object "it" refers to
        self.it_place: str | None = None  # the place "it" refers to ("put the x into it")
        self.taken: str | None = None  # an object taken out, waiting for where it goes

    # -- writing nodes ------------------------------------------------------------------------------------------

    def node(self, op: str, args: dict[str, str], kind: str = "motor") -> str:
        nid = f"{self.prefix}n{len(self.nodes) + 1}"
        deps = [self.nodes[-1]["id"]] if self.nodes else []
        self.nodes.append({"id": nid, "op": op, "args": args, "deps": deps, "kind": kind})
        return nid

    def variable(self, name: str, vtype: str, description: str) -> str:
        self.variables.setdefault(name, {"name": name, "type": vtype, "description": description})
        return f"?{name}"

    def is_drawer(self, ref: str | None) -> bool:
        if ref is None:
            return False
        if ref.startswith("?"):
            return self.variables.get(ref[1:], {}).get("type") == "drawer"
        return ref in DRAWERS

    def look_all(self) -> None:
        """Look into every drawer not yet seen open, closing each again."""
        if self.explored:
            return
        self.explored = self.used_drawers = True
        for d in DRAWERS:
            if d in self.contents:
                continue
            self.node("look inside", {"target": d})
            self.node("shut", {"target": d})

    def close_all(self) -> None:
        for d in sorted(self.open):
            self.node("shut", {"target": d})
        self.open.clear()

    def region_object(self, place: str) -> str:
        """?object_on_<place> / ?object_in_<place>, searched for at its first mention."""
        word = "in" if place in ("bowl", "bin", *DRAWERS) else "on"
        name = f"object_{word}_{place}"
        if name not in self.variables:
            self.variable(name, "object", f"the object that was {word} the {place.replace('_', ' ')}")
            self.node("search", {"region": place, "variable": f"?{name}"}, kind="cognitive")
            self.place[f"?{name}"] = place
        return f"?{name}"

    def first_moved(self) -> str:
        if not self.moved:
            raise Unreadable("'the object moved first' refers to no earlier move")
        if "first_moved" not in self.variables:
            self.variable("first_moved", "object", "the object moved first")
            self.node("bind", {"variable": "?first_moved"}, kind="cognitive")
            self.place["?first_moved"] = self.place.get(self.moved[0], "")
            self.origin["?first_moved"] = self.origin.get(self.moved[0], "")
        return "?first_moved"

    def first_found(self) -> str:
        if not self.found:
            raise Unreadable("'the object found first' refers to nothing found earlier")
        if "first_found" not in self.variables:
            self.variable("first_found", "object", "the object found first")
            self.node("bind", {"variable": "?first_found"}, kind="cognitive")
            self.place["?first_found"] = self.place.get(self.found[0], "")
        return "?first_found"

    def move(self, obj: str, target: str) -> None:
        """Move `obj` to `target`: from a drawer with fetch (and close it), into a drawer with stow. In a revised plan
        (a prefix), nothing when the belief or the plan so far already has it there: a plan revised after a drop must
        not carry again what was placed before it (the goal still names it). The first plan is the instruction's
        whole decomposition, as written."""
        src = self.place.get(obj)
        if self.prefix and src == target and not obj.startswith("?"):
            self.origin.setdefault(obj, src)
            self.moved.append(obj)
            self.it = obj
            return
        if src is None and not obj.startswith("?") and self.explored:
            name = f"drawer_of_{obj}"
            src = self.variable(name, "drawer", f"the drawer the {obj.replace('_', ' ')} was seen in")
            self.node("search", {"target": obj, "variable": src}, kind="cognitive")
        self.origin.setdefault(obj, src or "")
        if self.is_drawer(src) and src not in self.open:
            self.used_drawers = True
            self.node("fetch", {"object": obj, "source": src, "target": target})
            self.node("shut", {"target": src})
        elif self.is_drawer(target) and target not in self.open:
            self.used_drawers = True
            self.node("stow", {"object": obj, "target": target})
        else:
            self.node("move" if obj.startswith("?") else "put", {"object": obj, "target": target})
        self.moved.append(obj)
        self.place[obj] = target
        self.it = obj

    def press(self, n: int) -> None:
        self.node(
            "press" if n == 1 else "press repeatedly", {"target": "button"} | ({} if n == 1 else {"times": str(n)})
        )
        self.presses += n

    # -- the result ---------------------------------------------------------------------------------------------

    def document(self, text: str) -> dict[str, Any]:
        return {
            "format": PLAN_FORMAT,
            "instruction": text,
            "variables": list(self.variables.values()),
            "nodes": self.nodes,
        }

    def goal_list(self) -> tuple[Goal, ...]:
        goals: list[Goal] = []
        if self.count_goal is not None:
            goals.append(self.count_goal)
        else:
            final: dict[str, str] = {}
            for obj in self.moved:
                final[obj] = self.place[obj]
            goals += [Goal("at", obj, place) for obj, place in final.items()]
        if self.presses:
            goals.append(Goal("presses", "button", number=self.presses))
        if self.per_full:
            goals.append(Goal("presses_per_full", "button"))
        if self.used_drawers:
            goals.append(Goal("closed"))
        return tuple(goals)


def explored_contents(belief: SceneBelief) -> dict[str, set[str]]:
    """For each drawer seen open (an observed open=true fact, now or in its history), the objects ever believed in
    it: what looking inside showed, kept after the drawer closed."""
    out: dict[str, set[str]] = {}
    for d in DRAWERS:
        key = (d, "open", None)
        facts = [*belief.history(key), *([belief.get(*key)] if belief.get(*key) else [])]
        if any(f.value is True and f.status.value == "observed" for f in facts):
            out[d] = set()
    for f in belief.query(predicate="in"):
        if f.object in out:
            hist = [*belief.history(f.key), f]
            if any(h.value is True for h in hist):
                out[f.object].add(f.subject)
    return out


class Unreadable(Exception):
    """A clause the parser cannot read; the message says which and why."""


class NeedsBelief(Unreadable):
    """A clause the belief does not (yet) support; the instruction itself was read."""
