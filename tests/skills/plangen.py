"""Valid plans by forward simulation over generated scenes, and an independent checker of compiled plans.

The checker is a small simulator of holding / open / in / on / presses written directly over the scene JSON; it
shares no code with `harnesswam.skills.world` or `harnesswam.skills.conditions`, so it can catch the compiler
accepting a plan that does not run.
"""

from __future__ import annotations

import random
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

from hypothesis import strategies as st

COLORS = ("red", "blue", "green", "yellow")
SHAPES = ("cube", "cylinder", "sphere")
DRAWERS = ("top_drawer", "middle_drawer", "bottom_drawer")
POSITION = {
    "top_drawer": "the upper drawer",
    "middle_drawer": "the middle drawer",
    "bottom_drawer": "the lowest drawer",
}
IN_TYPES = frozenset({"bowl", "bin", "drawer"})
WORDS = {
    "pick": ("pick", "pick", "grab", "pick up", "Pick_Up", "grasp"),
    "place": ("place", "place", "put", "put down", "set"),
    "open": ("open", "open", "pull out", "open up"),
    "close": ("close", "close", "shut", "push in"),
    "press": ("press", "press", "hit", "tap"),
    "go_home": ("go_home", "go home", "return home"),
    "transfer": ("transfer", "move", "bring"),
    "retrieve": ("retrieve", "take out", "fetch"),
    "press_times": ("press_times", "press repeatedly"),
}
TIMES = {1: ("1", "one"), 2: ("2", "two", "Two"), 3: ("3", "three")}


# -- the independent simulator -----------------------------------------------------------------------------------


@dataclass
class State:
    """Holding, drawer states, object locations and press counts, read from a scene JSON."""

    types: dict[str, str]
    opened: dict[str, bool]
    loc: dict[str, tuple[str, str]]
    presses: dict[str, int]
    holding: str | None
    bindings: dict[str, str] = field(default_factory=dict)

    @classmethod
    def of(cls, scene: Mapping[str, Any]) -> State:
        ents = scene["entities"]
        return cls(
            {e: v["type"] for e, v in ents.items()},
            {e: v["state"]["open"] for e, v in ents.items() if v["type"] == "drawer"},
            {r["subject"]: (r["predicate"], r["object"]) for r in scene.get("relations", [])},
            {e: v["state"]["presses"] for e, v in ents.items() if v["type"] == "button"},
            scene.get("holding"),
            {k: v for k, v in scene.get("bindings", {}).items() if v is not None},
        )

    def copy(self) -> State:
        return State(
            self.types, dict(self.opened), dict(self.loc), dict(self.presses), self.holding, dict(self.bindings)
        )

    def to_scene(self) -> dict[str, Any]:
        ents: dict[str, Any] = {}
        for e, t in self.types.items():
            state = {"open": self.opened[e]} if t == "drawer" else {"presses": self.presses[e]} if t == "button" else {}
            attrs = dict(zip(("color", "shape"), e.split("_"), strict=True)) if t == "object" else {}
            ents[e] = {"type": t, "state": state, "attributes": attrs}
        rels = [{"predicate": p, "subject": x, "object": c} for x, (p, c) in self.loc.items()]
        return {
            "format": "harnesswam.scene/v1",
            "entities": ents,
            "relations": rels,
            "holding": self.holding,
            "bindings": dict(self.bindings),
        }

    def reachable(self, x: str) -> bool:
        """An object not shut in a closed drawer, or a receptacle that is not a closed drawer."""
        if self.types[x] == "drawer":
            return self.opened[x]
        if self.types[x] == "object":
            if self.holding == x:
                return True
            where = self.loc.get(x)
            return where is not None and (self.types[where[1]] != "drawer" or self.opened[where[1]])
        return True

    def holds(self, text: str) -> bool:
        """Evaluate one declared condition (the forms the generator and the compiler write)."""
        m = re.fullmatch(r"\s*(not\s+)?([a-z_]+)\((.*)\)\s*", text)
        assert m is not None, text
        args = [a.strip() for a in m.group(3).split(",") if a.strip()]
        args = [self.bindings.get(a[1:], a) if a.startswith("?") else a for a in args]
        value = self._atom(m.group(2), args)
        return value != bool(m.group(1))

    def _atom(self, pred: str, a: list[str]) -> bool:
        if pred == "holding":
            return self.holding == a[0]
        if pred == "free_gripper":
            return self.holding is None
        if pred in ("open", "closed"):
            return self.opened.get(a[0]) is (pred == "open")
        if pred in ("in", "on"):
            return self.holding != a[0] and self.loc.get(a[0]) == (pred, a[1])
        if pred == "count":
            return self.presses.get(a[0]) == int(a[1])
        raise AssertionError(f"the checker does not know {pred!r}")

    def run(self, n: Mapping[str, Any]) -> str | None:
        """Apply one compiled node; the problem if it cannot run here."""
        for c in n["pre"]:
            if not self.holds(c):
                return f"{n['id']}: declared precondition {c} is false"
        if n["kind"] == "cognitive":
            return None
        a = {k: self.bindings.get(v[1:], v) if v.startswith("?") else v for k, v in n["args"].items()}
        op = n["op"]
        if n["eff"]:
            return f"{n['id']}: the generator writes no effects"
        if op in ("pick", "open", "close", "press") and self.holding is not None:
            return f"{n['id']}: {op} with {self.holding} in the gripper"
        match op:
            case "go_home":
                pass
            case "pick":
                if not self.reachable(a["object"]):
                    return f"{n['id']}: {a['object']} cannot be reached"
                self.holding = a["object"]
                self.loc.pop(a["object"], None)
            case "place":
                rel = "in" if self.types[a["target"]] in IN_TYPES else "on"
                if self.holding != a["object"] or not self.reachable(a["target"]) or a.get("relation") != rel:
                    return f"{n['id']}: cannot place {a['object']} {a.get('relation')} {a['target']}"
                self.loc[a["object"]], self.holding = (rel, a["target"]), None
            case "open" | "close":
                if self.opened[a["target"]] is (op == "open"):
                    return f"{n['id']}: {a['target']} is already {'open' if op == 'open' else 'closed'}"
                self.opened[a["target"]] = op == "open"
            case "press":
                self.presses[a["target"]] += 1
            case _:
                return f"{n['id']}: {op} is not a scripted primitive"
        return None


def check_order(scene: Mapping[str, Any], nodes: list[Mapping[str, Any]], order: list[str]) -> list[str]:
    """The problems found running `nodes` in `order` from `scene` (one at most: it stops there)."""
    state, by_id = State.of(scene), {n["id"]: n for n in nodes}
    for nid in order:
        problem = state.run(by_id[nid])
        if problem:
            return [problem]
    return []


def topological_orders(
    nodes: list[Mapping[str, Any]], rnd: random.Random, k: int, done: set[str]
) -> Iterator[list[str]]:
    """The list order and k random topological orders (dependencies in `done` count as met)."""
    yield [n["id"] for n in nodes]
    for _ in range(k):
        deps = {n["id"]: set(n["deps"]) - done for n in nodes}
        order: list[str] = []
        while deps:
            ready = sorted(nid for nid, ds in deps.items() if not ds)
            pick = rnd.choice(ready)
            order.append(pick)
            del deps[pick]
            for ds in deps.values():
                ds.discard(pick)
        yield order


def final_state(scene: Mapping[str, Any], nodes: list[Mapping[str, Any]]) -> State:
    """The state after running the nodes in list order (which must be valid)."""
    state = State.of(scene)
    for n in nodes:
        assert state.run(n) is None
    return state


# -- the generator -----------------------------------------------------------------------------------------------


def gen_scene(rnd: random.Random) -> dict[str, Any]:
    """A random tabletop scene with known drawer states."""
    ents: dict[str, Any] = {"table": {"type": "table", "state": {}, "attributes": {}}}
    for name in ("plate", "bowl", "bin"):
        if rnd.random() < 0.7:
            ents[name] = {"type": name, "state": {}, "attributes": {}}
    for d in DRAWERS:
        if rnd.random() < 0.75:
            ents[d] = {"type": "drawer", "state": {"open": rnd.random() < 0.35}, "attributes": {}}
    if rnd.random() < 0.8:
        ents["button"] = {"type": "button", "state": {"presses": rnd.randint(0, 2)}, "attributes": {}}
    places = [e for e in ents if e != "button"]
    rels, holding = [], None
    for obj in rnd.sample([f"{c}_{s}" for c in COLORS for s in SHAPES], rnd.randint(1, 4)):
        color, shape = obj.split("_")
        ents[obj] = {"type": "object", "state": {}, "attributes": {"color": color, "shape": shape}}
        if holding is None and rnd.random() < 0.15:
            holding = obj
            continue
        c = rnd.choice(places)
        rels.append({"predicate": "in" if ents[c]["type"] in IN_TYPES else "on", "subject": obj, "object": c})
    drawers = [d for d in DRAWERS if d in ents]
    bindings = {"d": rnd.choice(drawers)} if drawers and rnd.random() < 0.4 else {}
    return {
        "format": "harnesswam.scene/v1",
        "entities": ents,
        "relations": rels,
        "holding": holding,
        "bindings": bindings,
    }


@dataclass
class Case:
    """A generated plan, its scene, and what the generator knows about it."""

    scene: dict[str, Any]
    plan: dict[str, Any]
    shuffled: bool
    repairs_needed: bool  # the generator left out an open or a pick for the compiler to insert
    final: State  # the intended final state (in list order)


class _Gen:
    def __init__(self, rnd: random.Random, scene: dict[str, Any]) -> None:
        self.rnd, self.state = rnd, State.of(scene)
        self.nodes: list[dict[str, Any]] = []
        self.barrier: int | None = None  # every later node must come after this one
        self.repairs_needed = False
        self.last_pick: str | None = None  # the object of the plan's own pick, when it was the last node

    def mention(self, e: str) -> str:
        r = self.rnd.random()
        if self.state.bindings.get("d") == e and r < 0.4:
            return "?d"
        if r < 0.25:
            return POSITION.get(e, "the " + e.replace("_", " "))
        return e

    def emit(self, op: str, kind: str, args: dict[str, str], pre: tuple[str, ...] = (), barrier: bool = False) -> None:
        i = len(self.nodes)
        earlier = [n["id"] for n in self.nodes]
        deps = set()
        if earlier and self.rnd.random() < 0.5:
            deps.add(earlier[-1])
        if earlier and self.rnd.random() < 0.4:
            deps.add(self.rnd.choice(earlier))
        if self.barrier is not None and not any(int(d[1:]) >= self.barrier for d in deps):
            deps.add(f"n{self.barrier}")
        word = self.rnd.choice(WORDS[op]) if op in WORDS else op
        node = {"id": f"n{i}", "op": word, "args": args, "deps": sorted(deps), "kind": kind}
        if pre:
            node["pre"] = list(pre)
        self.nodes.append(node)
        if barrier:
            self.barrier = i
        self.last_pick = args["object"] if op == "pick" else None

    def step(self) -> None:
        """Emit one feasible step (or a composite) and advance the state."""
        s, rnd = self.state, self.rnd
        objs = [e for e, t in s.types.items() if t == "object"]
        recv = [e for e, t in s.types.items() if t in ("plate", "table", "bowl", "bin", "drawer")]
        drawers, buttons = list(s.opened), list(s.presses)
        choices = []
        if s.holding is None:
            choices += [("pick", x) for x in objs if s.reachable(x)] * 3
            choices += [("forgot_open", x) for x in objs if x in s.loc and s.types[s.loc[x][1]] == "drawer"]
            choices += [("open", d) for d in drawers if not s.opened[d]] * 2
            choices += [("close", d) for d in drawers if s.opened[d]] * 2
            choices += [("noop_open", d) for d in drawers if s.opened[d]]
            choices += [("press", b) for b in buttons] + [("press_times", b) for b in buttons]
            choices += [("transfer", x) for x in objs if s.reachable(x)]
            choices += [("retrieve", x) for x in objs if x in s.loc and s.types[s.loc[x][1]] == "drawer"]
            choices += [("forgot_pick", x) for x in objs if s.reachable(x)]
        else:
            choices += [("place", s.holding)] * 6
            if self.last_pick == s.holding and any(not s.opened[d] for d in drawers):
                choices.append(("place_shut", s.holding))
        choices += [("go_home", ""), ("observe", ""), ("verify", "")]
        kind, x = rnd.choice(choices)
        targets = [t for t in recv if s.reachable(t) and s.loc.get(x, ("", ""))[1] != t]
        if not targets and kind in ("place", "forgot_pick", "transfer"):
            kind = "go_home"
        getattr(self, "_" + kind)(x, targets)

    def _pick(self, x: str, _: list[str]) -> None:
        self.emit("pick", "motor", {"object": self.mention(x)})
        self.state.holding = x
        self.state.loc.pop(x, None)

    def _forgot_open(self, x: str, _: list[str]) -> None:
        self.state.opened[self.state.loc[x][1]] = True
        self.repairs_needed = True
        self.emit("pick", "motor", {"object": self.mention(x)}, barrier=True)
        self.state.holding = x
        self.state.loc.pop(x, None)

    def _place_to(self, x: str, t: str, barrier: bool = False) -> None:
        args = {"object": self.mention(x), "target": self.mention(t)}
        if self.rnd.random() < 0.3:
            args["relation"] = self.rnd.choice(["in", "on", "into", "onto"])
        self.emit("place", "motor", args, barrier=barrier)
        self.state.loc[x] = ("in" if self.state.types[t] in IN_TYPES else "on", t)
        self.state.holding = None

    def _place(self, x: str, targets: list[str]) -> None:
        self._place_to(x, self.rnd.choice(targets))

    def _place_shut(self, x: str, _: list[str]) -> None:
        d = self.rnd.choice([d for d, v in self.state.opened.items() if not v])
        self.state.opened[d] = True
        self.repairs_needed = True
        self._place_to(x, d, barrier=True)

    def _forgot_pick(self, x: str, targets: list[str]) -> None:
        self.repairs_needed = True
        self.state.loc.pop(x, None)
        self._place_to(x, self.rnd.choice(targets), barrier=True)

    def _open(self, d: str, _: list[str]) -> None:
        self.emit("open", "motor", {"target": self.mention(d)})
        self.state.opened[d] = True

    def _noop_open(self, d: str, _: list[str]) -> None:
        self.emit("open", "motor", {"target": self.mention(d)})

    def _close(self, d: str, _: list[str]) -> None:
        self.emit("close", "motor", {"target": self.mention(d)})
        self.state.opened[d] = False

    def _press(self, b: str, _: list[str]) -> None:
        self.emit("press", "motor", {"target": b})
        self.state.presses[b] += 1

    def _press_times(self, b: str, _: list[str]) -> None:
        k = self.rnd.randint(1, 3)
        self.emit("press_times", "motor", {"target": b, "times": self.rnd.choice(TIMES[k])})
        self.state.presses[b] += k

    def _transfer(self, x: str, targets: list[str]) -> None:
        t = self.rnd.choice(targets)
        self.emit("transfer", "motor", {"object": self.mention(x), "target": self.mention(t)})
        self.state.loc[x] = ("in" if self.state.types[t] in IN_TYPES else "on", t)

    def _retrieve(self, x: str, _: list[str]) -> None:
        src = self.state.loc[x][1]
        self.state.opened[src] = True
        targets = [t for t in self.state.types if self.state.types[t] in ("plate", "table", "bowl", "bin", "drawer")]
        t = self.rnd.choice([t for t in targets if t != src and self.state.reachable(t)])
        self.emit("retrieve", "motor", {"object": self.mention(x), "source": self.mention(src), "target": t})
        self.state.loc[x] = ("in" if self.state.types[t] in IN_TYPES else "on", t)
        self.state.holding = None

    def _go_home(self, _: str, __: list[str]) -> None:
        self.emit("go_home", "motor", {})

    def _observe(self, _: str, __: list[str]) -> None:
        self.emit("observe", "cognitive", {"target": self.rnd.choice(sorted(self.state.types))})

    def _verify(self, _: str, __: list[str]) -> None:
        s = self.state
        facts = [f"count({b}, {n})" for b, n in s.presses.items()]
        facts += [f"{p}({x}, {c})" for x, (p, c) in s.loc.items()]
        facts += [f"{'open' if v else 'closed'}({d})" for d, v in s.opened.items()]
        facts += [f"holding({s.holding})"] if s.holding else ["free_gripper()"]
        self.emit("verify", "cognitive", {}, pre=(self.rnd.choice(facts),))


@st.composite
def valid_cases(draw: st.DrawFn, min_nodes: int = 5, max_nodes: int = 40) -> Case:
    """A scene and a plan built by forward simulation of feasible steps (so the plan is valid as listed)."""
    rnd = draw(st.randoms(use_true_random=False))
    scene = gen_scene(rnd)
    gen = _Gen(rnd, scene)
    for _ in range(rnd.randint(min_nodes, max_nodes)):
        gen.step()
    nodes, shuffled = gen.nodes, rnd.random() < 0.2
    if shuffled:  # another order consistent with the dependencies
        by_id = {n["id"]: n for n in nodes}
        nodes = [by_id[i] for i in list(topological_orders(nodes, rnd, 1, set()))[1]]
    variables = [{"name": "d", "type": "drawer", "description": "a drawer"}]
    plan = {"format": "harnesswam.plan/v1", "instruction": "generated", "variables": variables, "nodes": nodes}
    return Case(scene, plan, shuffled, gen.repairs_needed, gen.state)
