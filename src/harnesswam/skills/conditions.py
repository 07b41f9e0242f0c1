"""The condition language of preconditions and effects, and its parser.

Grammar (whitespace is free)::

    condition := "not" condition | atom
    atom      := predicate "(" [argument ("," argument)*] ")"
    argument  := entity | "?" variable | integer | "+" integer

Predicates and their arguments:

==================  ==============================================================================
``holding(x)``      the gripper holds x
``free_gripper()``  the gripper holds nothing
``open(d)``         the articulated entity d is open (``closed(d)`` is the same as ``not open(d)``)
``closed(d)``       d is closed
``in(x, c)``        x is inside c
``on(x, s)``        x rests on s
``at(x, y)``        x is in or on y, whichever y's type takes (a bowl: in, a plate: on)
``visible(x)``      x can be seen
``accessible(x)``   x can be reached: not inside a closed openable; an openable is accessible when open.
                    Derived from the state, so it may not be an effect.
``count(b, n)``     b has been pressed n times; as an effect ``count(b, +k)`` adds k presses
==================  ==============================================================================

Arguments are entity ids (or, inside the ontology, parameter role names) or variables ``?name``.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

from harnesswam.errors import UserError

ARITY: Mapping[str, int] = MappingProxyType(
    {
        "holding": 1,
        "free_gripper": 0,
        "open": 1,
        "closed": 1,
        "in": 2,
        "on": 2,
        "at": 2,
        "visible": 1,
        "accessible": 1,
        "count": 2,
    }
)
DERIVED = frozenset({"accessible"})  # evaluated from the state, never asserted
MAX_LENGTH = 500
_TOKEN = re.compile(
    r"\s*(?:(?P<name>[A-Za-z_][A-Za-z0-9_]*)|(?P<var>\?[A-Za-z_][A-Za-z0-9_]*)|(?P<int>[+-]?\d{1,9})"
    r"|(?P<punct>[(),]))"
)


class ConditionError(UserError):
    """A condition that does not parse or is not allowed where it is used."""


@dataclass(frozen=True)
class Literal:
    """One (possibly negated) atom; integer arguments are kept as their text ("3", "+1")."""

    predicate: str
    args: tuple[str, ...]
    negated: bool = False

    def __str__(self) -> str:
        atom = f"{self.predicate}({', '.join(self.args)})"
        return f"not {atom}" if self.negated else atom

    @property
    def variables(self) -> tuple[str, ...]:
        """Names of the variables this literal mentions."""
        return tuple(a[1:] for a in self.args if a.startswith("?"))

    def substitute(self, mapping: Mapping[str, str]) -> Literal:
        """Replace arguments that are keys of `mapping` (roles, or ``?var`` references) by their values."""
        return Literal(self.predicate, tuple(mapping.get(a, a) for a in self.args), self.negated)

    def entity_args(self) -> tuple[str, ...]:
        """The arguments that name entities or variables (not the count)."""
        return self.args[:1] if self.predicate == "count" else self.args


def parse_condition(text: str, effect: bool = False) -> Literal:
    """Parse one condition; `effect=True` applies the rules of effects (no derived predicates, increments)."""
    if not isinstance(text, str):
        raise ConditionError(f"a condition must be a string, got {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise ConditionError(f"condition is longer than {MAX_LENGTH} characters")
    tokens = _tokenize(text)
    negated = False
    while tokens and tokens[0] == ("name", "not"):
        negated, tokens = not negated, tokens[1:]
    if len(tokens) < 3 or tokens[0][0] != "name" or tokens[1] != ("punct", "(") or tokens[-1] != ("punct", ")"):
        raise ConditionError(f"condition {text!r} must look like predicate(arg, ...) or not predicate(...)")
    pred = tokens[0][1]
    if pred not in ARITY:
        raise ConditionError(f"condition {text!r}: unknown predicate {pred!r}; known: {sorted(ARITY)}")
    args = _arguments(tokens[2:-1], text)
    if len(args) != ARITY[pred]:
        raise ConditionError(f"condition {text!r}: {pred} takes {ARITY[pred]} argument(s), got {len(args)}")
    lit = Literal(pred, tuple(v for _, v in args), negated)
    _check_kinds(lit, [k for k, _ in args], text, effect)
    return lit


def parse_conditions(texts: Iterable[str], effect: bool = False) -> tuple[Literal, ...]:
    """Parse a list of conditions."""
    return tuple(parse_condition(t, effect) for t in texts)


def _tokenize(text: str) -> list[tuple[str, str]]:
    tokens, pos = [], 0
    stripped = text.rstrip()
    while pos < len(stripped):
        m = _TOKEN.match(stripped, pos)
        if m is None or m.end() == pos:
            raise ConditionError(f"condition {text!r}: unexpected character {stripped[pos : pos + 1]!r} at {pos}")
        kind = m.lastgroup or "punct"
        tokens.append((kind, m.group(kind)))
        pos = m.end()
    return tokens


def _arguments(tokens: list[tuple[str, str]], text: str) -> list[tuple[str, str]]:
    if not tokens:
        return []
    args = []
    for i, tok in enumerate(tokens):
        want_comma = i % 2 == 1
        if want_comma != (tok == ("punct", ",")) or (not want_comma and tok[0] == "punct"):
            raise ConditionError(f"condition {text!r}: arguments must be separated by single commas")
        if not want_comma:
            args.append(tok)
    if tokens[-1] == ("punct", ","):
        raise ConditionError(f"condition {text!r}: trailing comma")
    return args


def _check_kinds(lit: Literal, kinds: list[str], text: str, effect: bool) -> None:
    for i, kind in enumerate(kinds):
        is_count = lit.predicate == "count" and i == 1
        if is_count != (kind == "int"):
            what = "an integer" if is_count else "an entity or ?variable"
            raise ConditionError(f"condition {text!r}: argument {i + 1} of {lit.predicate} must be {what}")
    if lit.predicate == "count":
        n = lit.args[1]
        if n.startswith("-") or (n.startswith("+") and not effect):
            raise ConditionError(f"condition {text!r}: a count is a non-negative integer (+k only in effects)")
    if effect and lit.predicate in DERIVED:
        raise ConditionError(f"condition {text!r}: {lit.predicate} is derived from the state and cannot be an effect")
    if effect and lit.negated and lit.predicate in ("count", "free_gripper", "at"):
        raise ConditionError(f"condition {text!r}: 'not {lit.predicate}' is not a meaningful effect")
