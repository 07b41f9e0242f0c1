"""The skill ontology P*: primitives p = (tau, Theta, Pre, Eff, Term, Rec) in six families (paper eq. primitive).

Entity types and their traits decide which entity may fill which parameter role. Preconditions and effects are
written in the condition language of `harnesswam.skills.conditions` with the parameter *roles* as arguments
(``holding(object)``); the compiler substitutes the node's entities before simulating. Cognitive operations
(observe, verify, search, bind, count, remember, wait) are listed separately: they are valid task-graph nodes of
kind cognitive and are never sent to a WAM.

The tables are immutable; `ontology()` returns the shipped one. Extending the ontology means building an
`Ontology` with more primitives (`Ontology(primitives={...}, cognitive=...)`).
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from harnesswam.skills.conditions import Literal, parse_conditions


class EntityType(enum.StrEnum):
    """The closed set of scene entity types."""

    OBJECT = "object"
    PLATE = "plate"
    BOWL = "bowl"
    BIN = "bin"
    DRAWER = "drawer"
    BUTTON = "button"
    TABLE = "table"


class Trait(enum.StrEnum):
    """What an entity type affords; parameter roles require one trait."""

    ANY = "any"  # every entity
    GRASPABLE = "graspable"  # can be picked up and held
    STACKABLE = "stackable"  # another object can be stacked on it
    RECEPTACLE = "receptacle"  # an object can be placed in or on it
    CONTAINER = "container"  # receptacle whose relation is "in"
    SURFACE = "surface"  # receptacle whose relation is "on"
    OPENABLE = "openable"  # articulated: open / closed state
    PRESSABLE = "pressable"  # counts presses
    OPAQUE = "opaque"  # hides what is inside


TYPE_TRAITS: Mapping[EntityType, frozenset[Trait]] = MappingProxyType(
    {
        EntityType.OBJECT: frozenset({Trait.GRASPABLE, Trait.STACKABLE}),
        EntityType.PLATE: frozenset({Trait.RECEPTACLE, Trait.SURFACE}),
        EntityType.TABLE: frozenset({Trait.RECEPTACLE, Trait.SURFACE}),
        EntityType.BOWL: frozenset({Trait.RECEPTACLE, Trait.CONTAINER}),
        EntityType.BIN: frozenset({Trait.RECEPTACLE, Trait.CONTAINER, Trait.OPAQUE}),
        EntityType.DRAWER: frozenset({Trait.RECEPTACLE, Trait.CONTAINER, Trait.OPENABLE}),
        EntityType.BUTTON: frozenset({Trait.PRESSABLE}),
    }
)


def has_trait(entity_type: EntityType, trait: Trait) -> bool:
    """Whether entities of `entity_type` afford `trait`."""
    return trait is Trait.ANY or trait in TYPE_TRAITS[entity_type]


def relation_for(entity_type: EntityType) -> str | None:
    """The spatial word of placing something at an entity of this type: "in", "on", or None (not a receptacle)."""
    traits = TYPE_TRAITS[entity_type]
    if Trait.CONTAINER in traits:
        return "in"
    if Trait.SURFACE in traits or Trait.STACKABLE in traits:
        return "on"
    return None


class Family(enum.StrEnum):
    """The six operation families of P* (paper eq. primitive_ontology)."""

    MOTION = "motion"  # free-space motion
    GRASP = "grasp"  # object acquisition and release
    CONTACT = "contact"  # contact-rich interaction
    ARTICULATION = "articulation"  # articulated-object manipulation
    ASSEMBLY = "assembly"  # assembly
    TOOL = "tool"  # tool use


@dataclass(frozen=True)
class Param:
    """One typed parameter role of an operation."""

    role: str  # argument key in a plan node, e.g. "object"
    trait: Trait = Trait.ANY  # the entity filling it must afford this
    optional: bool = False  # cognitive operations may leave roles out


@dataclass(frozen=True)
class Primitive:
    """A motor primitive p = (tau, Theta, Pre, Eff, Term, Rec)."""

    name: str
    family: Family
    interaction: str  # tau_p: the interaction type, free text
    params: tuple[Param, ...]  # Theta_p
    pre: tuple[Literal, ...]  # Pre_p over the roles
    eff: tuple[Literal, ...]  # Eff_p over the roles
    term: str  # Term_p: termination criterion (template over roles)
    rec: str  # Rec_p: recovery rule

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(p.role for p in self.params)

    def param(self, role: str) -> Param | None:
        return next((p for p in self.params if p.role == role), None)


@dataclass(frozen=True)
class CognitiveOp:
    """An information operation: a valid graph node of kind cognitive, never a WAM prompt."""

    name: str
    purpose: str
    params: tuple[Param, ...]  # all optional; values are entities or ?variables
    binds: bool = False  # whether the operation can bind the ?variables in its args

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(p.role for p in self.params)

    def param(self, role: str) -> Param | None:
        return next((p for p in self.params if p.role == role), None)


@dataclass(frozen=True)
class Ontology:
    """P*: the primitives by name and the cognitive operations by name."""

    primitives: Mapping[str, Primitive]
    cognitive: Mapping[str, CognitiveOp] = field(default_factory=dict)

    def primitive(self, name: str) -> Primitive | None:
        return self.primitives.get(name)

    def by_family(self, family: Family) -> tuple[Primitive, ...]:
        return tuple(p for p in self.primitives.values() if p.family is family)


def _p(role: str, trait: Trait = Trait.ANY) -> Param:
    return Param(role, trait)


def _prim(
    name: str,
    family: Family,
    interaction: str,
    params: tuple[Param, ...],
    pre: str,
    eff: str,
    term: str,
    rec: str = "drive back to the skill's start state and retry",
) -> Primitive:
    split = lambda text: [c.strip() for c in text.split(";") if c.strip()]  # noqa: E731
    return Primitive(
        name,
        family,
        interaction,
        params,
        parse_conditions(split(pre)),
        parse_conditions(split(eff), effect=True),
        term,
        rec,
    )


_OBJ, _TGT = _p("object", Trait.GRASPABLE), _p("target", Trait.ANY)
_HELD_AT = "holding(object); accessible(target)"


def _primitives() -> dict[str, Primitive]:
    m, g, c, a, s, t = Family.MOTION, Family.GRASP, Family.CONTACT, Family.ARTICULATION, Family.ASSEMBLY, Family.TOOL
    free_obj = "free_gripper(); accessible(object)"
    prims = [
        _prim("move_to", m, "free-space reach", (_TGT,), "", "", "the gripper is next to the {target}"),
        _prim("go_home", m, "free-space motion", (), "", "", "the arm is at its home pose", "retry"),
        _prim("retreat", m, "free-space motion", (), "", "", "the gripper has backed away", "retry"),
        _prim("pick", g, "prehensile grasp", (_OBJ,), free_obj, "holding(object)", "the {object} is lifted"),
        _prim(
            "release",
            g,
            "open the gripper",
            (_OBJ,),
            "holding(object)",
            "free_gripper()",
            "the gripper is open and empty",
        ),
        _prim(
            "place",
            g,
            "prehensile transport and release",
            (_OBJ, _p("target", Trait.RECEPTACLE)),
            _HELD_AT,
            "at(object, target)",
            "the {object} rests {relation} the {target} and the gripper is open",
        ),
        _prim("push", c, "non-prehensile push", (_OBJ,), free_obj, "", "the {object} has moved"),
        _prim(
            "press",
            c,
            "press down and release",
            (_p("target", Trait.PRESSABLE),),
            "free_gripper()",
            "count(target, +1)",
            "the {target} went down and came back up",
        ),
        _prim(
            "slide",
            c,
            "non-prehensile slide",
            (_OBJ, _p("target", Trait.SURFACE)),
            free_obj,
            "on(object, target)",
            "the {object} is on the {target}",
        ),
        _prim("flip", c, "non-prehensile flip", (_OBJ,), free_obj, "", "the {object} is upside down"),
        _prim(
            "open",
            a,
            "pull an articulated part",
            (_p("target", Trait.OPENABLE),),
            "free_gripper(); closed(target)",
            "open(target)",
            "the {target} is open",
        ),
        _prim(
            "close",
            a,
            "push an articulated part",
            (_p("target", Trait.OPENABLE),),
            "free_gripper(); open(target)",
            "closed(target)",
            "the {target} is closed",
        ),
        _prim("turn", a, "rotate a grasped part", (_OBJ,), free_obj, "", "the {object} has turned"),
        _prim(
            "insert",
            s,
            "insertion",
            (_OBJ, _p("target", Trait.CONTAINER)),
            _HELD_AT,
            "in(object, target)",
            "the {object} is inside the {target}",
        ),
        _prim(
            "stack",
            s,
            "stacking",
            (_OBJ, _p("target", Trait.STACKABLE)),
            _HELD_AT,
            "on(object, target)",
            "the {object} rests on the {target}",
        ),
        _prim(
            "screw",
            s,
            "screwing",
            (_OBJ, _p("target", Trait.STACKABLE)),
            _HELD_AT,
            "on(object, target)",
            "the {object} is screwed onto the {target}",
        ),
        _prim(
            "pour",
            t,
            "pour from a held vessel",
            (_OBJ, _p("target", Trait.CONTAINER)),
            _HELD_AT,
            "",
            "the {object} is upright again above the {target}",
        ),
        _prim(
            "wipe",
            t,
            "wipe with a held tool",
            (_OBJ, _p("target", Trait.SURFACE)),
            "holding(object)",
            "",
            "the {target} has been wiped",
        ),
        _prim(
            "scoop",
            t,
            "scoop with a held tool",
            (_OBJ, _p("target", Trait.CONTAINER)),
            _HELD_AT,
            "",
            "the {object} is lifted out of the {target}",
        ),
        _prim(
            "stir",
            t,
            "stir with a held tool",
            (_OBJ, _p("target", Trait.CONTAINER)),
            _HELD_AT,
            "",
            "the {object} has circled inside the {target}",
        ),
        _prim("shake", t, "shake a held object", (_OBJ,), "holding(object)", "", "the {object} has been shaken"),
    ]
    return {p.name: p for p in prims}


def _cognitive() -> dict[str, CognitiveOp]:
    opt = lambda role: Param(role, Trait.ANY, optional=True)  # noqa: E731
    ops = [
        CognitiveOp("observe", "look at an entity and update the scene belief", (opt("target"),), binds=True),
        CognitiveOp("verify", "check that conditions hold in the current evidence", (opt("target"),)),
        CognitiveOp(
            "search",
            "look for an entity and bind a variable to it",
            (opt("target"), opt("region"), opt("variable")),
            binds=True,
        ),
        CognitiveOp("bind", "bind a variable from accumulated evidence", (opt("variable"), opt("entity")), binds=True),
        CognitiveOp("count", "count events or entities and remember the number", (opt("target"),)),
        CognitiveOp("remember", "store a fact in task memory", (opt("target"),)),
        CognitiveOp("wait", "let time pass without moving", ()),
    ]
    return {o.name: o for o in ops}


_ONTOLOGY = Ontology(primitives=MappingProxyType(_primitives()), cognitive=MappingProxyType(_cognitive()))


def ontology() -> Ontology:
    """The shipped ontology P* (immutable)."""
    return _ONTOLOGY


def binds(op: str) -> bool:
    """Whether `op` is a cognitive operation that can bind the ?variables in its arguments (observe, search, bind)."""
    cog = ontology().cognitive.get(op)
    return cog is not None and cog.binds
