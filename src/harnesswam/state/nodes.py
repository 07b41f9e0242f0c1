"""Task-graph nodes v = (op, args, pre, eff, term, rec) and variables (paper eq. task_node), their errors and checks.

`harnesswam.state.graph` re-exports every public name here; import them from there.
"""

from __future__ import annotations

import enum
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from harnesswam.errors import HarnessError, UserError

VAR_REF = re.compile(r"\?([A-Za-z_][A-Za-z0-9_]*)")  # a variable reference inside an argument or a condition
_VAR_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_NODE_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.:/\-]*")
MAX_ID_LENGTH = 128


class GraphError(UserError):
    """A malformed graph or plan: bad field, duplicate or unknown id, missing dependency, cycle."""


class HistoryInvarianceError(HarnessError):
    """An attempt to change a node that has started, a done node's status, or a variable a started node uses."""


class TransitionError(HarnessError):
    """An illegal status transition that does not touch history (e.g. pending -> done, starting an unready node)."""


class NodeKind(enum.StrEnum):
    """Motor nodes move the robot; cognitive nodes acquire evidence, verify, bind variables or update memory."""

    MOTOR = "motor"
    COGNITIVE = "cognitive"


class NodeStatus(enum.StrEnum):
    """Execution status: pending -> running -> done | failed; failed -> running is a retry."""

    PENDING = "pending"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True)
class Variable:
    """A symbolic variable x in X: an entity not yet identified, with the entity type it must have."""

    name: str
    type: str
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _VAR_NAME.fullmatch(self.name):
            raise GraphError(f"variable name {self.name!r} must be an identifier ([A-Za-z_][A-Za-z0-9_]*)")
        if not isinstance(self.type, str) or not self.type.strip():
            raise GraphError(f"variable {self.name!r}: type must be a non-empty string, got {self.type!r}")
        if not isinstance(self.description, str):
            raise GraphError(f"variable {self.name!r}: description must be a string, got {self.description!r}")

    def to_json(self) -> dict[str, Any]:
        """The JSON object of this variable (same shape in plans and graphs)."""
        return {"name": self.name, "type": self.type, "description": self.description}


@dataclass(frozen=True)
class Node:
    """One task-graph node v = (op, args, pre, eff, term, rec) plus its dependencies, kind and compiled extras."""

    id: str
    op: str
    args: Mapping[str, str]  # parameter role -> entity id or "?variable"; stored read-only, sorted by role
    deps: tuple[str, ...]  # ids of nodes that must be done first
    kind: NodeKind
    pre: tuple[str, ...] = ()  # preconditions in the condition language
    eff: tuple[str, ...] = ()  # expected effects in the condition language
    term: str = ""  # termination criterion, free text
    rec: str = ""  # recovery strategy, free text
    required: bool = True  # whether task completion needs this node done
    prompt: str | None = None  # canonical WAM prompt (compiled motor nodes)
    budget: int | None = None  # node execution budget T_k in control steps
    origin: str = "plan"  # "plan" | "expanded:<composite id>" | "repair:<repair kind>"
    _frozen_args: tuple[tuple[str, str], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_node_id(self.id, "node id")
        where = f"node {self.id!r}"
        if not isinstance(self.op, str) or not self.op.strip():
            raise GraphError(f"{where}: op must be a non-empty string, got {self.op!r}")
        if not isinstance(self.args, Mapping):
            raise GraphError(f"{where}: args must be an object mapping roles to entities, got {self.args!r}")
        items = []
        for role, value in self.args.items():
            if not isinstance(role, str) or not role.strip():
                raise GraphError(f"{where}: argument role {role!r} must be a non-empty string")
            if not isinstance(value, str) or not value.strip():
                raise GraphError(f"{where}: args[{role!r}] must be a non-empty string, got {value!r}")
            if value.startswith("?") and not VAR_REF.fullmatch(value):
                raise GraphError(f"{where}: args[{role!r}] = {value!r} is not a valid variable reference ?name")
            items.append((role, value))
        items.sort()
        object.__setattr__(self, "_frozen_args", tuple(items))
        object.__setattr__(self, "args", MappingProxyType(dict(items)))
        object.__setattr__(self, "deps", _str_tuple(self.deps, f"{where}: deps"))
        for dep in self.deps:
            _check_node_id(dep, f"{where}: dependency")
        if len(set(self.deps)) != len(self.deps):
            raise GraphError(f"{where}: deps list a node twice: {list(self.deps)}")
        if self.id in self.deps:
            raise GraphError(f"{where}: depends on itself")
        object.__setattr__(self, "kind", parse_enum(NodeKind, self.kind, f"{where}: kind"))
        object.__setattr__(self, "pre", _str_tuple(self.pre, f"{where}: pre"))
        object.__setattr__(self, "eff", _str_tuple(self.eff, f"{where}: eff"))
        for name in ("term", "rec", "origin"):
            if not isinstance(getattr(self, name), str):
                raise GraphError(f"{where}: {name} must be a string, got {getattr(self, name)!r}")
        if not isinstance(self.required, bool):
            raise GraphError(f"{where}: required must be true or false, got {self.required!r}")
        if self.prompt is not None and not isinstance(self.prompt, str):
            raise GraphError(f"{where}: prompt must be a string or null, got {self.prompt!r}")
        if self.budget is not None and (type(self.budget) is not int or self.budget < 1):
            raise GraphError(f"{where}: budget must be a positive integer or null, got {self.budget!r}")

    @classmethod
    def prechecked(
        cls,
        id: str,
        op: str,
        args: Mapping[str, str],
        deps: tuple[str, ...],
        kind: NodeKind | str,
        pre: tuple[str, ...],
        eff: tuple[str, ...],
        term: str,
        rec: str,
        required: bool,
        prompt: str | None,
        budget: int | None,
        origin: str,
    ) -> Node:
        """A node from fields its producer has already checked (the compiler, whose input passed the plan schema),
        without running the checks again: node construction was most of a compile's time. The tests re-check
        every compiled node with the full constructor."""
        node = object.__new__(cls)
        items = tuple(sorted(args.items()))
        values = {
            "id": id,
            "op": op,
            "args": MappingProxyType(dict(items)),
            "deps": tuple(deps),
            "kind": NodeKind(kind),
        }
        values |= {"pre": tuple(pre), "eff": tuple(eff), "term": term, "rec": rec, "required": required}
        values |= {"prompt": prompt, "budget": budget, "origin": origin, "_frozen_args": items}
        for name, value in values.items():
            object.__setattr__(node, name, value)
        return node

    def __hash__(self) -> int:
        fields = (self.id, self.op, self._frozen_args, self.deps, self.kind, self.pre, self.eff, self.term, self.rec)
        return hash((*fields, self.required, self.prompt, self.budget, self.origin))

    def variables(self) -> tuple[str, ...]:
        """Names of the variables this node refers to (in args, pre or eff), sorted."""
        texts = [*self.args.values(), *self.pre, *self.eff]
        return tuple(sorted({m.group(1) for t in texts for m in VAR_REF.finditer(t)}))

    def to_json(self) -> dict[str, Any]:
        """The full JSON object of this node (every field, so the round trip is lossless)."""
        return {
            "id": self.id,
            "op": self.op,
            "args": dict(self.args),
            "deps": list(self.deps),
            "kind": self.kind.value,
            "pre": list(self.pre),
            "eff": list(self.eff),
            "term": self.term,
            "rec": self.rec,
            "required": self.required,
            "prompt": self.prompt,
            "budget": self.budget,
            "origin": self.origin,
        }


def index_nodes(nodes: Iterable[Node]) -> dict[str, Node]:
    out: dict[str, Node] = {}
    for n in nodes:
        if not isinstance(n, Node):
            raise GraphError(f"expected a Node, got {n!r}")
        if n.id in out:
            raise GraphError(f"duplicate node id {n.id!r}")
        out[n.id] = n
    return out


def index_variables(variables: Iterable[Variable]) -> dict[str, Variable]:
    out: dict[str, Variable] = {}
    for v in variables:
        if not isinstance(v, Variable):
            raise GraphError(f"expected a Variable, got {v!r}")
        if v.name in out:
            raise GraphError(f"duplicate variable {v.name!r}")
        out[v.name] = v
    return out


def check_structure(nodes: Iterable[Node], variables: Mapping[str, Variable]) -> None:
    """Every dependency exists, every referenced variable is declared, and the graph is acyclic (Kahn, O(V+E))."""
    index = {n.id: n for n in nodes}
    indegree = dict.fromkeys(index, 0)
    dependents: dict[str, list[str]] = {nid: [] for nid in index}
    for n in index.values():
        for d in n.deps:
            if d not in index:
                raise GraphError(f"node {n.id!r} depends on {d!r}, which is not in the graph")
            indegree[n.id] += 1
            dependents[d].append(n.id)
        undeclared = [v for v in n.variables() if v not in variables]
        if undeclared:
            raise GraphError(f"node {n.id!r} refers to undeclared variable(s) {['?' + v for v in undeclared]}")
    queue = [nid for nid, k in indegree.items() if k == 0]
    seen = 0
    while queue:
        nid = queue.pop()
        seen += 1
        for m in dependents[nid]:
            indegree[m] -= 1
            if indegree[m] == 0:
                queue.append(m)
    if seen != len(index):
        cyclic = [nid for nid, k in indegree.items() if k > 0]
        raise GraphError(f"the dependencies form a cycle through node(s) {cyclic[:10]}")


def is_ancestor(
    a: str,
    deps: Iterable[str],
    deps_of: Callable[[str], Iterable[str] | None],
    prune: Callable[[str], bool] | None = None,
) -> bool:
    """Whether node `a` is reached from the dependencies `deps` of some node by following `deps_of` (None: not a
    node of the graph); nodes for which `prune` is true are not looked through (iterative, each node once)."""
    stack, seen = list(deps), set()
    while stack:
        d = stack.pop()
        if d == a:
            return True
        if d in seen:
            continue
        seen.add(d)
        nxt = deps_of(d)
        if nxt is not None and (prune is None or not prune(d)):
            stack.extend(nxt)
    return False


def _check_node_id(value: Any, what: str) -> None:
    if not isinstance(value, str) or not _NODE_ID.fullmatch(value) or len(value) > MAX_ID_LENGTH:
        raise GraphError(
            f"{what} {value!r} must be a string of letters, digits and _ . : / - (at most {MAX_ID_LENGTH}),"
            " starting with a letter or digit"
        )


def _str_tuple(value: Any, what: str) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, (list, tuple)):
        raise GraphError(f"{what} must be a list of strings, got {value!r}")
    for item in value:
        if not isinstance(item, str) or not item.strip():
            raise GraphError(f"{what} must contain non-empty strings, got {item!r}")
    return tuple(value)


def parse_enum(cls: type[enum.StrEnum], value: Any, what: str) -> Any:
    try:
        return cls(value)
    except (ValueError, TypeError):
        raise GraphError(f"{what} must be one of {[m.value for m in cls]}, got {value!r}") from None


def diff(old: Node, new: Node) -> str:
    a, b = old.to_json(), new.to_json()
    return ", ".join(f"{k}: {a[k]!r} -> {b[k]!r}" for k in a if a[k] != b[k])
