"""Normalization and aliasing: operator expressions to canonical ops, entity mentions to scene ids.

Deterministic table lookups, no learning. An operator expression is lowercased, ``_``/``-`` become spaces and
it is looked up among canonical names and `OP_ALIASES`; anything else stays unknown. An entity mention is
resolved only where the alias is safe: an exact id or display name; a drawer position word (the upper drawer
-> top_drawer); or descriptive words (colour, shape, type and their synonyms) that fit exactly one entity. A
mention that fits several entities is *ambiguous* and reported with its candidates, never guessed.
"""

from __future__ import annotations

import enum
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

from harnesswam.skills.composites import COMPOSITES
from harnesswam.skills.ontology import EntityType, ontology
from harnesswam.skills.scene import SceneState

_PHRASES: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {
        "pick": ("grab", "grasp", "take", "lift", "seize", "pick up", "grab up", "take up", "lift up", "get hold of"),
        "place": (
            "put",
            "set",
            "drop",
            "lay",
            "deposit",
            "put down",
            "set down",
            "place down",
            "put on",
            "set on",
            "place on",
            "put in",
            "place in",
            "drop in",
            "drop on",
        ),
        "release": ("ungrasp", "let go", "let go of", "drop off", "open gripper", "open the gripper"),
        "open": ("pull out", "pull open", "slide open", "open up"),
        "close": ("shut", "push in", "push closed", "slide closed", "slide shut", "close up"),
        "press": ("hit", "tap", "click", "depress", "push button", "push the button", "press down"),
        "go_home": ("home", "go home", "return home", "return to home", "move home", "reset pose", "go to home pose"),
        "move_to": ("reach", "approach", "go to", "move over", "reach for", "move near"),
        "retreat": ("withdraw", "back off", "move away"),
        "push": ("shove", "nudge"),
        "turn": ("rotate", "twist"),
        "insert": ("put into", "slot in"),
        "stack": ("pile", "stack on"),
        "pour": ("tip", "pour into"),
        "wipe": ("clean", "wipe down"),
        "observe": ("look", "inspect", "check", "peek", "view", "examine", "look at", "look into"),
        "verify": ("confirm", "check that", "make sure"),
        "search": ("find", "locate", "look for", "search for"),
        "count": ("tally", "count presses"),
        "remember": ("memorize", "note", "store fact"),
        "transfer": ("move", "bring", "carry", "relocate", "move object"),
        "retrieve": ("fetch", "take out", "get out", "retrieve from"),
        "put_away": ("store", "stow", "put back"),
        "look_inside": ("look inside", "check inside", "peek inside", "peek into"),
        "press_times": ("press repeatedly", "press n times"),
    }
)


def _alias_table() -> dict[str, str]:
    return {phrase: op for op, phrases in _PHRASES.items() for phrase in phrases}


OP_ALIASES: Mapping[str, str] = MappingProxyType(_alias_table())
_SEP = re.compile(r"[\s_\-]+")


def canonical_ops() -> frozenset[str]:
    """Every canonical op name: primitives, cognitive ops and composites."""
    return frozenset(_CANONICAL.values())


def _canonical_table() -> dict[str, str]:
    o = ontology()
    return {c.replace("_", " "): c for c in (*o.primitives, *o.cognitive, *COMPOSITES)}


_CANONICAL: Mapping[str, str] = MappingProxyType(_canonical_table())  # "go home" -> "go_home"


def normalize_operator(text: str) -> str | None:
    """The canonical op an operator expression means, or None when it is unknown."""
    key = _SEP.sub(" ", text.strip().lower()).strip(" .!")
    return _CANONICAL.get(key) or OP_ALIASES.get(key)


class Resolution(enum.StrEnum):
    """How an entity mention was resolved."""

    EXACT = "exact"  # the mention is the id
    ALIAS = "alias"  # a safe alias mapped it to one id
    AMBIGUOUS = "ambiguous"  # it fits several entities
    UNKNOWN = "unknown"  # it fits none


@dataclass(frozen=True)
class EntityMatch:
    """The result of resolving one mention."""

    mention: str
    status: Resolution
    entity: str | None = None  # the id for EXACT / ALIAS
    candidates: tuple[str, ...] = ()  # the ids an AMBIGUOUS mention fits


_ARTICLES = frozenset({"the", "a", "an", "that", "this", "one"})
_POSITION: Mapping[str, str] = MappingProxyType(
    {
        "top": "top_drawer",
        "upper": "top_drawer",
        "highest": "top_drawer",
        "uppermost": "top_drawer",
        "first": "top_drawer",
        "middle": "middle_drawer",
        "center": "middle_drawer",
        "centre": "middle_drawer",
        "second": "middle_drawer",
        "bottom": "bottom_drawer",
        "lower": "bottom_drawer",
        "lowest": "bottom_drawer",
        "third": "bottom_drawer",
        "last": "bottom_drawer",
    }
)
_SYNONYMS: Mapping[str, str] = MappingProxyType(
    {
        "block": "cube",
        "box": "cube",
        "cubes": "cube",
        "blocks": "cube",
        "can": "cylinder",
        "cylinders": "cylinder",
        "dish": "plate",
        "tray": "plate",
        "trash": "bin",
        "basket": "bin",
        "bucket": "bin",
        "counter": "table",
        "tabletop": "table",
        "desk": "table",
        "switch": "button",
        "drawers": "drawer",
        "item": "object",
        "thing": "object",
        "toy": "object",
        "grey": "gray",
    }
)
_TYPE_WORDS = frozenset(t.value for t in EntityType)


def resolve_entity(mention: str, scene: SceneState) -> EntityMatch:
    """Map a mention to a scene entity id when that is safe; report ambiguity with the candidates."""
    if mention in scene.entities:
        return EntityMatch(mention, Resolution.EXACT, mention)
    words = [w for w in _SEP.sub(" ", mention.lower()).strip(" .").split(" ") if w and w not in _ARTICLES]
    if not words:
        return EntityMatch(mention, Resolution.UNKNOWN)
    joined = "_".join(words)
    if joined in scene.entities:
        return EntityMatch(mention, Resolution.ALIAS, joined)
    words = [_SYNONYMS.get(w, w) for w in words]
    if words[-1] == "drawer" and len(words) == 2 and words[0] in _POSITION:
        target = _POSITION[words[0]]
        found = target in scene.entities
        return EntityMatch(mention, Resolution.ALIAS if found else Resolution.UNKNOWN, target if found else None)
    fits = [e for e in scene.entities.values() if all(_describes(w, e) for w in words)]
    return _verdict(mention, [e.id for e in fits])


def _describes(word: str, entity: object) -> bool:
    e = entity  # an Entity
    if word == e.type.value or (word == "container" and e.type.value in ("bowl", "bin", "drawer")):
        return True
    if word in _TYPE_WORDS:
        return False
    if word in e.id.split("_"):
        return True
    return any(isinstance(v, str) and v.lower() == word for v in e.attributes.values())


def _verdict(mention: str, ids: Iterable[str]) -> EntityMatch:
    ids = tuple(sorted(ids))
    if len(ids) == 1:
        return EntityMatch(mention, Resolution.ALIAS, ids[0])
    if len(ids) > 1:
        return EntityMatch(mention, Resolution.AMBIGUOUS, candidates=ids)
    return EntityMatch(mention, Resolution.UNKNOWN)
