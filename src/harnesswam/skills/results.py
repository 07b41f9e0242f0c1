"""What the projection compiler returns: a `CompiledPlan` or `Infeasible`, with the closed code sets.

`ViolationCode` and `RepairKind` are closed; docs/formats.md gives an example of each. The four *input* codes
(`INPUT_CODES`) mean the document is not a well-formed plan graph; the CLI reports them as invalid input (exit 2).
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from harnesswam.state.graph import PLAN_FORMAT, Node, TaskGraph, Variable

COMPILED_FORMAT = "harnesswam.compiled/v1"


class ViolationCode(enum.StrEnum):
    """Why a plan cannot be projected onto the executable space (the closed set)."""

    INVALID_STRUCTURE = "invalid_structure"  # not a harnesswam.plan/v1 document (type, missing/unknown key, value)
    DUPLICATE_NODE = "duplicate_node"  # two nodes share an id
    MISSING_DEPENDENCY = "missing_dependency"  # a dependency names no node
    CYCLE = "cycle"  # the dependencies form a cycle
    UNKNOWN_OPERATOR = "unknown_operator"  # op is no primitive, composite, cognitive op or known alias
    UNSUPPORTED_OPERATOR = "unsupported_operator"  # a primitive of P* outside the WAM's executable set P_W
    KIND_MISMATCH = "kind_mismatch"  # a cognitive op marked motor, or a motor op marked cognitive
    MISSING_ARGUMENT = "missing_argument"  # a required parameter role has no argument
    UNEXPECTED_ARGUMENT = "unexpected_argument"  # an argument role the operation does not have
    UNKNOWN_ENTITY = "unknown_entity"  # an argument or condition names no scene entity
    AMBIGUOUS_ENTITY = "ambiguous_entity"  # a mention fits several scene entities
    TYPE_MISMATCH = "type_mismatch"  # the entity (or variable type) lacks the trait the role needs
    UNKNOWN_VARIABLE = "unknown_variable"  # ?name is not declared in the plan's variables
    UNBOUND_VARIABLE = "unbound_variable"  # a motor node uses a variable no binding or earlier cognitive node binds
    INVALID_CONDITION = "invalid_condition"  # a pre/eff string does not parse
    PRECONDITION_VIOLATED = "precondition_violated"  # a precondition is false in the simulated state
    HOLDING_CONFLICT = "holding_conflict"  # the single-arm holding state forbids the step
    EFFECT_CONFLICT = "effect_conflict"  # a declared effect contradicts what the primitive does


INPUT_CODES = frozenset(
    {
        ViolationCode.INVALID_STRUCTURE,
        ViolationCode.DUPLICATE_NODE,
        ViolationCode.MISSING_DEPENDENCY,
        ViolationCode.CYCLE,
    }
)


class RepairKind(enum.StrEnum):
    """The changes the compiler makes on its own (the closed set); every one is listed in the result."""

    NORMALIZE_OPERATOR = "normalize_operator"  # an operator expression mapped to its canonical op (grab -> pick)
    RESOLVE_ALIAS = "resolve_alias"  # an entity mention mapped to a scene id (the upper drawer -> top_drawer)
    EXPAND_COMPOSITE = "expand_composite"  # a composite op replaced by its primitive sequence
    CORRECT_RELATION = "correct_relation"  # a wrong stated relation (on a bowl) replaced by the type's (in)
    INSERT_OPEN = "insert_open"  # open(d) inserted before a step that needs the closed d open
    INSERT_PICK = "insert_pick"  # pick(x) inserted before a step that needs x held while the gripper is free
    INSERT_DEPENDENCY = "insert_dependency"  # an edge added from the node whose effect a precondition relies on
    DROP_NOOP = "drop_noop"  # a step removed whose effect already holds (opening an open drawer)


@dataclass(frozen=True)
class Violation:
    """One violated constraint: its code, the node it concerns (None: the whole plan) and a readable message."""

    code: ViolationCode
    node: str | None
    message: str

    def to_json(self) -> dict[str, Any]:
        return {"code": self.code.value, "node": self.node, "message": self.message}


@dataclass(frozen=True)
class Repair:
    """One change the compiler made."""

    kind: RepairKind
    node: str  # the node created, changed or removed
    message: str

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind.value, "node": self.node, "message": self.message}


@dataclass(frozen=True)
class Assumption:
    """A condition the simulation could not decide (unknown state) and took to hold."""

    node: str
    condition: str
    message: str

    def to_json(self) -> dict[str, Any]:
        return {"node": self.node, "condition": self.condition, "message": self.message}


@dataclass(frozen=True)
class CompiledPlan:
    """An executable plan G_exec: canonical task-graph nodes, the repairs made and the assumptions taken.

    Every motor node whose arguments are bound carries its canonical WAM prompt; cognitive nodes and motor nodes on
    unbound variables have prompt None (until re-projection after the binding)."""

    instruction: str
    profile: str  # capability profile name
    variables: tuple[Variable, ...]
    nodes: tuple[Node, ...]
    repairs: tuple[Repair, ...] = ()
    assumptions: tuple[Assumption, ...] = ()

    @property
    def executable(self) -> bool:
        return True

    def node(self, node_id: str) -> Node:
        return next(n for n in self.nodes if n.id == node_id)

    def to_plan(self) -> dict[str, Any]:
        """This plan as a raw plan document (re-projecting it returns it unchanged)."""
        return {
            "format": PLAN_FORMAT,
            "instruction": self.instruction,
            "variables": [v.to_json() for v in self.variables],
            "nodes": [n.to_json() for n in self.nodes],
        }

    def to_json(self) -> dict[str, Any]:
        return {
            "format": COMPILED_FORMAT,
            "status": "executable",
            "instruction": self.instruction,
            "profile": self.profile,
            "variables": [v.to_json() for v in self.variables],
            "nodes": [n.to_json() for n in self.nodes],
            "repairs": [r.to_json() for r in self.repairs],
            "assumptions": [a.to_json() for a in self.assumptions],
        }

    def to_graph(self, bindings: Mapping[str, str] | None = None) -> TaskGraph:
        """A pending `TaskGraph` of this plan for the runtime (with `bindings` as its beta)."""
        return TaskGraph(self.nodes, self.variables, bindings=dict(bindings or {}), instruction=self.instruction)


@dataclass(frozen=True)
class Infeasible:
    """The verdict bottom: no feasible projection exists; the violations say why (for replanning)."""

    violations: tuple[Violation, ...]
    instruction: str = ""
    profile: str = ""

    @property
    def executable(self) -> bool:
        return False

    @property
    def invalid_input(self) -> bool:
        """Whether the document itself is malformed (the CLI's exit code 2) rather than infeasible."""
        return any(v.code in INPUT_CODES for v in self.violations)

    def codes(self) -> tuple[ViolationCode, ...]:
        return tuple(v.code for v in self.violations)

    def to_json(self) -> dict[str, Any]:
        return {
            "format": COMPILED_FORMAT,
            "status": "infeasible",
            "instruction": self.instruction,
            "profile": self.profile,
            "violations": [v.to_json() for v in self.violations],
        }
