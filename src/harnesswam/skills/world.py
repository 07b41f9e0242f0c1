"""The symbolic world the compiler simulates plans in: three-valued evaluation and effect application.

A condition evaluates to True, False or None (*unknown*). Unknown arises from null scene state (a drawer whose
``open`` is null, an object with no location relation) and from unbound variables. The compiler never turns
unknown into a violation: it takes the condition to hold and records an `Assumption`; it never takes unknown to
be false either (so it never inserts a repair on a guess).

Effect semantics (single arm, functional locations):

- ``holding(x)``: the gripper holds x; x is no longer in/on anything.
- ``in/on/at(x, y)``: x is now in/on y; if x was held, the gripper is free.
- ``free_gripper()`` / ``not holding(x)``: the gripper is empty; where the released object went is unknown.
- ``open(d)`` / ``closed(d)`` / ``not ...``: the articulation state; ``count(b, +k)`` adds k presses.
- An effect on an *unbound* variable ``?v`` makes every fact it could touch unknown (every entity of the
  variable's type); ``holding(?v)`` also records that the gripper holds ``?v``.

Every fact remembers the node that last set it (`provenance`), which the compiler uses to add dependency edges.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from harnesswam.skills.conditions import Literal
from harnesswam.skills.ontology import EntityType, Trait, has_trait, relation_for
from harnesswam.skills.scene import SceneState

Truth = bool | None
Location = tuple[str, str] | None  # ("in" | "on", container id), or None when unknown
_MAX_DEPTH = 8  # objects stacked on objects: how deep accessibility looks


def _not(value: Truth) -> Truth:
    return None if value is None else not value


@dataclass
class World:
    """Mutable simulation state built from a `SceneState`; copy() before speculative changes."""

    types: Mapping[str, EntityType]
    var_types: Mapping[str, EntityType]  # declared types of unbound variables
    opened: dict[str, Truth]
    presses: dict[str, int | None]
    location: dict[str, Location]
    visible: dict[str, Truth]
    holding: str | None  # an object id, "?var", or None (gripper empty)
    provenance: dict[tuple[str, ...], str] = field(default_factory=dict)

    @classmethod
    def from_scene(cls, scene: SceneState, var_types: Mapping[str, EntityType]) -> World:
        """The initial world of a scene; bound variables are substituted before simulation."""
        types = {eid: e.type for eid, e in scene.entities.items()}
        opened = {
            eid: _truth(e.state.get("open")) for eid, e in scene.entities.items() if has_trait(e.type, Trait.OPENABLE)
        }
        presses = {
            eid: _count(e.state.get("presses"))
            for eid, e in scene.entities.items()
            if has_trait(e.type, Trait.PRESSABLE)
        }
        location: dict[str, Location] = {eid: None for eid, t in types.items() if t is EntityType.OBJECT}
        for rel in scene.relations:
            location[rel.subject] = (rel.predicate, rel.object)
        visible = {eid: _truth(e.state.get("visible")) for eid, e in scene.entities.items()}
        return cls(types, dict(var_types), opened, presses, location, visible, scene.holding)

    def copy(self) -> World:
        return World(
            self.types,
            self.var_types,
            dict(self.opened),
            dict(self.presses),
            dict(self.location),
            dict(self.visible),
            self.holding,
            dict(self.provenance),
        )

    # -- evaluation -------------------------------------------------------------------------------------------

    def evaluate(self, lit: Literal) -> Truth:
        """The truth of a literal whose arguments are entity ids or unbound ``?variables``."""
        value = self._atom(lit.predicate, lit.args)
        return _not(value) if lit.negated else value

    def _atom(self, pred: str, args: tuple[str, ...]) -> Truth:
        if pred == "free_gripper":
            return self.holding is None
        if pred == "holding":
            return self._holding(args[0])
        if any(a.startswith("?") for a in args[: 1 if pred == "count" else 2]):
            return None
        match pred:
            case "open":
                return self.opened.get(args[0], False)
            case "closed":
                return _not(self.opened[args[0]]) if args[0] in self.opened else False
            case "in" | "on" | "at":
                return self._located(pred, args[0], args[1])
            case "visible":
                return self._visible(args[0])
            case "accessible":
                return self.accessible(args[0])
            case "count":
                n = self.presses.get(args[0], 0)
                return None if n is None else n == int(args[1])
        raise ValueError(f"unknown predicate {pred!r}")

    def _holding(self, x: str) -> Truth:
        if self.holding is None:
            return False
        if self.holding == x:
            return True
        return None if (x.startswith("?") or self.holding.startswith("?")) else False

    def _located(self, pred: str, x: str, y: str) -> Truth:
        if self.holding == x:
            return False
        if x not in self.location:
            return False  # not an object: never in or on anything
        loc = self.location[x]
        if loc is None:
            return None
        return loc[1] == y and (pred == "at" or loc[0] == pred)

    def _visible(self, x: str) -> Truth:
        if self.visible.get(x) is not None:
            return self.visible[x]
        if self.holding == x:
            return True
        enclosed = self.enclosure(x)
        if enclosed is not None:
            return False
        return None

    def accessible(self, x: str, depth: int = 0) -> Truth:
        """Whether x can be reached: an openable when open; anything else unless inside a closed openable."""
        if x.startswith("?"):
            return None
        if x in self.opened:
            return self.opened[x]
        if self.holding == x or x not in self.location or depth > _MAX_DEPTH:
            return True
        loc = self.location[x]
        if loc is None:
            return None
        container = loc[1]
        if container in self.opened:
            return self.opened[container]
        return self.accessible(container, depth + 1)

    def enclosure(self, x: str) -> str | None:
        """The closed openable (or opaque container) that hides x, if one is known to."""
        loc = self.location.get(x)
        if loc is None:
            return None
        c = loc[1]
        if self.opened.get(c) is False or has_trait(self.types[c], Trait.OPAQUE):
            return c
        return None

    def blocking_drawer(self, x: str) -> str | None:
        """The openable known closed that makes x inaccessible (x itself if it is that openable)."""
        if x in self.opened:
            return x if self.opened[x] is False else None
        loc = self.location.get(x)
        if loc is not None and self.opened.get(loc[1]) is False:
            return loc[1]
        return None

    def keys(self, lit: Literal) -> tuple[tuple[str, ...], ...]:
        """The provenance keys of the facts a literal reads."""
        a = lit.args
        match lit.predicate:
            case "holding" | "free_gripper":
                return (("holding",),)
            case "open" | "closed":
                return (("open", a[0]),)
            case "in" | "on" | "at" | "visible":
                return (("loc", a[0]),)
            case "accessible":
                loc = self.location.get(a[0])
                extra = (("open", loc[1]),) if loc is not None else ()
                return (("open", a[0]), ("loc", a[0]), *extra)
            case "count":
                return (("presses", a[0]),)
        return ()

    # -- effects ------------------------------------------------------------------------------------------------

    def apply(self, lit: Literal, node: str) -> None:
        """Make an effect literal true (see the module docstring for the semantics)."""
        a = lit.args
        pred = lit.predicate
        if pred not in ("free_gripper", "holding") and any(x.startswith("?") for x in lit.entity_args()):
            self._havoc(lit, node)
            return
        match pred, lit.negated:
            case "holding", False:
                if self.holding is not None and self.holding != a[0]:
                    self._release(node)
                for x in self._candidates(a[0], self.location):  # ?v could be any object of its type
                    self.location[x] = None
                    self.provenance[("loc", x)] = node
                self._set_holding(a[0], node)
            case "holding", True:
                if self.holding == a[0] or (self.holding or "").startswith("?") or a[0].startswith("?"):
                    self._release(node)
            case "free_gripper", _:
                self._release(node)
            case ("open", neg) | ("closed", neg):
                if a[0] in self.opened:
                    self.opened[a[0]] = (pred == "open") != neg
                    self.provenance[("open", a[0])] = node
            case ("in" | "on" | "at", False):
                self._place(a[0], a[1], pred, node)
            case ("in" | "on", True):
                if self.location.get(a[0]) == (pred, a[1]):
                    self.location[a[0]] = None
                    self.provenance[("loc", a[0])] = node
            case "visible", neg:
                self.visible[a[0]] = not neg
            case "count", _:
                self._count(a[0], a[1], node)

    def _set_holding(self, x: str, node: str) -> None:
        self.holding = x
        self.provenance[("holding",)] = node
        if not x.startswith("?"):
            self.provenance[("loc", x)] = node

    def _release(self, node: str) -> None:
        if self.holding is not None and not self.holding.startswith("?"):
            self.location[self.holding] = None
            self.provenance[("loc", self.holding)] = node
        self.holding = None
        self.provenance[("holding",)] = node

    def _place(self, x: str, y: str, pred: str, node: str) -> None:
        if x not in self.location:
            return
        rel = relation_for(self.types[y]) if pred == "at" else pred
        self.location[x] = (rel or pred, y)
        self.provenance[("loc", x)] = node
        if self.holding == x:
            self.holding = None
            self.provenance[("holding",)] = node

    def _count(self, b: str, n: str, node: str) -> None:
        if b not in self.presses:
            return
        if n.startswith("+"):
            cur = self.presses[b]
            self.presses[b] = None if cur is None else cur + int(n)
        else:
            self.presses[b] = int(n)
        self.provenance[("presses", b)] = node

    def _havoc(self, lit: Literal, node: str) -> None:
        """An effect on an unbound variable: every fact it could change becomes unknown."""
        pred, a = lit.predicate, lit.args
        if pred in ("open", "closed"):
            want = (pred == "open") != lit.negated
            for d in self._candidates(a[0], self.opened):
                if self.opened[d] is not want:
                    self.opened[d] = None
                self.provenance[("open", d)] = node
        elif pred == "count":
            for b in self._candidates(a[0], self.presses):
                self.presses[b] = None
                self.provenance[("presses", b)] = node
        elif pred in ("in", "on", "at"):
            movers = self._candidates(a[0], self.location)
            if self.holding is not None and (self.holding == a[0] or self.holding in movers):
                self.holding = None
                self.provenance[("holding",)] = node
            for x in movers:
                self.location[x] = None
                self.provenance[("loc", x)] = node

    def _candidates(self, arg: str, table: Mapping[str, object]) -> list[str]:
        if not arg.startswith("?"):
            return [arg] if arg in table else []
        vtype = self.var_types.get(arg[1:])
        return [e for e in table if vtype is None or self.types[e] is vtype]


def _truth(value: object) -> Truth:
    return value if isinstance(value, bool) else None


def _count(value: object) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None
