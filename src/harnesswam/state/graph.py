"""The task graph G = (V, E, X, beta) and its history invariance (paper eq. task_graph, eq. history_invariance).

Nodes are frozen definitions; the graph adds a status per node, declared symbolic variables and a partial
binding beta from variables to scene entities. A node that has *started* (running, done or failed) is part of the
physical history: its definition never changes, a done node never changes status, and a variable a started node
uses cannot be rebound. Every attempt to break this raises `HistoryInvarianceError`. Revisions replace only the
pending suffix (`replace_suffix`). Ordering is deterministic: nodes keep plan order, variables declaration order.
"""

from __future__ import annotations

import enum
import re
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from harnesswam.errors import HarnessError, UserError

FORMAT = "harnesswam.graph/v1"
PLAN_FORMAT = "harnesswam.plan/v1"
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
        object.__setattr__(self, "kind", _enum(NodeKind, self.kind, f"{where}: kind"))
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


class TaskGraph:
    """G = (V, E, X, beta): ordered nodes, dependency edges, declared variables, partial binding, node statuses."""

    def __init__(
        self,
        nodes: Iterable[Node],
        variables: Iterable[Variable] = (),
        bindings: Mapping[str, str] | None = None,
        status: Mapping[str, NodeStatus | str] | None = None,
        instruction: str = "",
        superseded: Iterable[str] = (),
    ) -> None:
        self._nodes: dict[str, Node] = _index_nodes(nodes)
        self._variables: dict[str, Variable] = _index_variables(variables)
        self._check_structure(self._nodes.values())
        if not isinstance(instruction, str):
            raise GraphError(f"instruction must be a string, got {instruction!r}")
        self.instruction = instruction
        self._status: dict[str, NodeStatus] = {nid: NodeStatus.PENDING for nid in self._nodes}
        for nid, st in (status or {}).items():
            self._require(nid)
            self._status[nid] = _enum(NodeStatus, st, f"status of node {nid!r}")
        self._bindings: dict[str, str] = {}
        for var, entity in (bindings or {}).items():
            self._check_binding(var, entity)
            self._bindings[var] = entity
        self._superseded: set[str] = set()
        for nid in superseded:
            self._require(nid)
            if self._status[nid] is not NodeStatus.FAILED:
                raise GraphError(f"node {nid!r} is listed as superseded but is {self._status[nid]}, not failed")
            self._superseded.add(nid)
        self._check_history_closed()

    # -- construction and serialization -------------------------------------------------------------------------

    @classmethod
    def from_plan(cls, plan: Any) -> TaskGraph:
        """Build an all-pending graph from a raw plan (`harnesswam.plan/v1`); a `GraphError` names what is wrong."""
        from harnesswam.state._graph_json import parse_plan

        return parse_plan(plan)

    @classmethod
    def from_json(cls, data: Any) -> TaskGraph:
        """Rebuild a graph written by `to_json` (`harnesswam.graph/v1`), statuses and bindings included."""
        from harnesswam.state._graph_json import parse_graph

        return parse_graph(data)

    def to_json(self) -> dict[str, Any]:
        """The lossless JSON form (`harnesswam.graph/v1`)."""
        return {
            "format": FORMAT,
            "instruction": self.instruction,
            "variables": [v.to_json() for v in self._variables.values()],
            "nodes": [n.to_json() for n in self._nodes.values()],
            "status": {nid: st.value for nid, st in self._status.items()},
            "bindings": {v: self._bindings[v] for v in self._variables if v in self._bindings},
            "superseded": [nid for nid in self._nodes if nid in self._superseded],
        }

    def copy(self) -> TaskGraph:
        """An independent copy (nodes are immutable and shared)."""
        return TaskGraph(
            self._nodes.values(),
            self._variables.values(),
            self._bindings,
            self._status,
            self.instruction,
            self._superseded,
        )

    def __eq__(self, other: object) -> bool:
        return isinstance(other, TaskGraph) and self.to_json() == other.to_json()

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        counts = {st.value: sum(1 for s in self._status.values() if s is st) for st in NodeStatus}
        return f"TaskGraph({len(self._nodes)} nodes, {counts}, bindings={self._bindings})"

    # -- queries ------------------------------------------------------------------------------------------------

    @property
    def nodes(self) -> tuple[Node, ...]:
        """All nodes in plan order."""
        return tuple(self._nodes.values())

    @property
    def variables(self) -> tuple[Variable, ...]:
        """Declared variables in declaration order."""
        return tuple(self._variables.values())

    @property
    def bindings(self) -> Mapping[str, str]:
        """The partial binding beta (a read-only view)."""
        return MappingProxyType(self._bindings)

    @property
    def superseded(self) -> tuple[str, ...]:
        """Failed nodes a revision gave up on: kept as history, ignored by `is_complete`, never retried."""
        return tuple(nid for nid in self._nodes if nid in self._superseded)

    def __len__(self) -> int:
        return len(self._nodes)

    def __iter__(self) -> Iterator[Node]:
        return iter(tuple(self._nodes.values()))

    def __contains__(self, node_id: object) -> bool:
        return node_id in self._nodes

    def node(self, node_id: str) -> Node:
        """The node with this id; `GraphError` if there is none."""
        return self._nodes[self._require(node_id)]

    def status(self, node_id: str) -> NodeStatus:
        """The status of one node."""
        return self._status[self._require(node_id)]

    def variable(self, name: str) -> Variable:
        """The declared variable with this name; `GraphError` if undeclared."""
        if name not in self._variables:
            raise GraphError(f"unknown variable {name!r}; declared: {sorted(self._variables)}")
        return self._variables[name]

    def ready(self) -> list[Node]:
        """Pending nodes whose dependencies are all done, in plan order."""
        done = NodeStatus.DONE
        return [
            n
            for n in self._nodes.values()
            if self._status[n.id] is NodeStatus.PENDING and all(self._status[d] is done for d in n.deps)
        ]

    def next_ready(self) -> Node | None:
        """The first ready node in plan order, or None."""
        ready = self.ready()
        return ready[0] if ready else None

    def started(self) -> tuple[str, ...]:
        """Ids of nodes that have started (running, done or failed), in plan order."""
        return tuple(nid for nid, st in self._status.items() if st is not NodeStatus.PENDING)

    def executed(self) -> tuple[str, ...]:
        """V_executed of eq. history_invariance: the same set as `started`."""
        return self.started()

    def pending(self) -> tuple[str, ...]:
        """Ids of pending nodes (the revisable suffix), in plan order."""
        return tuple(nid for nid, st in self._status.items() if st is NodeStatus.PENDING)

    def with_status(self, status: NodeStatus) -> tuple[str, ...]:
        """Ids of nodes having this status, in plan order."""
        return tuple(nid for nid, st in self._status.items() if st is status)

    def is_complete(self) -> bool:
        """Every required node is done (superseded failed nodes excepted)."""
        return all(
            self._status[n.id] is NodeStatus.DONE
            for n in self._nodes.values()
            if n.required and n.id not in self._superseded
        )

    def users_of(self, var: str) -> tuple[str, ...]:
        """Ids of nodes that refer to this variable, in plan order."""
        return tuple(n.id for n in self._nodes.values() if var in n.variables())

    def resolved_args(self, node: Node | str) -> dict[str, str]:
        """The node's args with bound variables replaced by their entities (unbound `?vars` stay)."""
        n = self.node(node) if isinstance(node, str) else node
        return {role: self._resolve(value) for role, value in n.args.items()}

    def resolved_conditions(self, node: Node | str) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """The node's (pre, eff) with bound variable references replaced by their entities."""
        n = self.node(node) if isinstance(node, str) else node
        sub = lambda text: VAR_REF.sub(lambda m: self._bindings.get(m.group(1), m.group(0)), text)  # noqa: E731
        return tuple(sub(c) for c in n.pre), tuple(sub(c) for c in n.eff)

    def unbound(self, node: Node | str) -> tuple[str, ...]:
        """Variables the node refers to that have no binding yet, sorted."""
        n = self.node(node) if isinstance(node, str) else node
        return tuple(v for v in n.variables() if v not in self._bindings)

    # -- status transitions -------------------------------------------------------------------------------------

    def mark_running(self, node_id: str) -> None:
        """pending (with all deps done) -> running, or failed -> running for a retry."""
        st = self.status(node_id)
        match st:
            case NodeStatus.DONE:
                raise HistoryInvarianceError(f"node {node_id!r} is done; a done node never runs again")
            case NodeStatus.RUNNING:
                raise TransitionError(f"node {node_id!r} is already running")
            case NodeStatus.FAILED if node_id in self._superseded:
                raise TransitionError(f"node {node_id!r} was superseded by a revision and cannot be retried")
            case NodeStatus.PENDING:
                waiting = [d for d in self._nodes[node_id].deps if self._status[d] is not NodeStatus.DONE]
                if waiting:
                    raise TransitionError(f"node {node_id!r} is not ready: dependencies {waiting} are not done")
        self._status[node_id] = NodeStatus.RUNNING

    def mark_done(self, node_id: str) -> None:
        """running -> done."""
        self._finish(node_id, NodeStatus.DONE)

    def mark_failed(self, node_id: str) -> None:
        """running -> failed."""
        self._finish(node_id, NodeStatus.FAILED)

    def _finish(self, node_id: str, to: NodeStatus) -> None:
        st = self.status(node_id)
        match st:
            case NodeStatus.DONE:
                raise HistoryInvarianceError(f"node {node_id!r} is done; its status can never change (to {to})")
            case NodeStatus.RUNNING:
                self._status[node_id] = to
            case _:
                raise TransitionError(f"node {node_id!r} is {st}; only a running node can become {to}")

    # -- bindings -----------------------------------------------------------------------------------------------

    def bind(self, var: str, entity: str) -> None:
        """Set beta(var) = entity; rebinding a variable that a started node uses raises `HistoryInvarianceError`."""
        self._check_binding(var, entity)
        old = self._bindings.get(var)
        if old is not None and old != entity:
            used = [nid for nid in self.users_of(var) if self._status[nid] is not NodeStatus.PENDING]
            if used:
                raise HistoryInvarianceError(
                    f"variable {var!r} is bound to {old!r} and used by started node(s) {used}; cannot rebind to "
                    f"{entity!r}"
                )
        self._bindings[var] = entity

    def unbind(self, var: str) -> None:
        """Remove beta(var); forbidden (`HistoryInvarianceError`) when a started node uses the variable."""
        self.variable(var)
        used = [nid for nid in self.users_of(var) if self._status[nid] is not NodeStatus.PENDING]
        if var in self._bindings and used:
            raise HistoryInvarianceError(f"variable {var!r} is used by started node(s) {used}; cannot unbind it")
        self._bindings.pop(var, None)

    # -- revision -----------------------------------------------------------------------------------------------

    def replace_suffix(
        self, nodes: Iterable[Node], variables: Iterable[Variable] | None = None, supersede: Iterable[str] = ()
    ) -> None:
        """Replace every pending node by `nodes`; started nodes stay exactly as they are.

        `nodes` may repeat started nodes (they must then be identical; they keep their place) and may depend on
        them. Started nodes come first in their old order, then the new nodes in the given order. `variables`, if
        given, replaces the declarations; a variable a started node uses must stay declared with the same type.
        Bindings of variables no longer declared are dropped. `supersede` lists failed nodes the revision gives
        up on. The graph is unchanged when an error is raised.
        """
        started = {nid: self._nodes[nid] for nid in self.started()}
        fresh: dict[str, Node] = {}
        for n in nodes:
            if not isinstance(n, Node):
                raise GraphError(f"replace_suffix expects Node objects, got {n!r}")
            if n.id in started:
                if n != started[n.id]:
                    raise HistoryInvarianceError(
                        f"node {n.id!r} has started ({self._status[n.id]}); its definition cannot change: "
                        f"{_diff(started[n.id], n)}"
                    )
                continue
            if n.id in fresh:
                raise GraphError(f"duplicate node id {n.id!r} in the revised suffix")
            fresh[n.id] = n
        new_vars = self._revised_variables(started.values(), variables)
        merged = {**started, **fresh}
        new_superseded = set(self._superseded)
        for nid in supersede:
            self._require(nid)
            if self._status[nid] is not NodeStatus.FAILED:
                raise TransitionError(f"only failed nodes can be superseded; {nid!r} is {self._status[nid]}")
            new_superseded.add(nid)
        for n in fresh.values():
            dead = [d for d in n.deps if d in new_superseded]
            if dead:
                raise GraphError(f"node {n.id!r} depends on superseded node(s) {dead}, which will never be done")
        _check_structure(merged.values(), new_vars)
        self._nodes = merged
        self._variables = new_vars
        self._status = {nid: self._status.get(nid, NodeStatus.PENDING) for nid in merged}
        self._bindings = {v: e for v, e in self._bindings.items() if v in new_vars}
        self._superseded = new_superseded

    def _revised_variables(self, started: Iterable[Node], variables: Iterable[Variable] | None) -> dict[str, Variable]:
        if variables is None:
            return dict(self._variables)
        new_vars = _index_variables(variables)
        for n in started:
            for var in n.variables():
                if var not in new_vars:
                    raise HistoryInvarianceError(f"variable {var!r} is used by started node {n.id!r}; it must stay")
                if new_vars[var].type != self._variables[var].type:
                    raise HistoryInvarianceError(
                        f"variable {var!r} is used by started node {n.id!r}; its type cannot change from "
                        f"{self._variables[var].type!r} to {new_vars[var].type!r}"
                    )
        return new_vars

    # -- internals ----------------------------------------------------------------------------------------------

    def _resolve(self, value: str) -> str:
        m = VAR_REF.fullmatch(value)
        return self._bindings.get(m.group(1), value) if m else value

    def _require(self, node_id: str) -> str:
        if node_id not in self._nodes:
            raise GraphError(f"unknown node id {node_id!r}")
        return node_id

    def _check_binding(self, var: str, entity: str) -> None:
        self.variable(var)
        if not isinstance(entity, str) or not entity.strip() or entity.startswith("?"):
            raise GraphError(f"binding of variable {var!r} must be an entity id, got {entity!r}")

    def _check_structure(self, nodes: Iterable[Node]) -> None:
        _check_structure(nodes, self._variables)

    def _check_history_closed(self) -> None:
        for n in self._nodes.values():
            if self._status[n.id] is NodeStatus.PENDING:
                continue
            waiting = [d for d in n.deps if self._status[d] is not NodeStatus.DONE]
            if waiting:
                raise GraphError(f"node {n.id!r} is {self._status[n.id]} but its dependencies {waiting} are not done")


def _index_nodes(nodes: Iterable[Node]) -> dict[str, Node]:
    out: dict[str, Node] = {}
    for n in nodes:
        if not isinstance(n, Node):
            raise GraphError(f"expected a Node, got {n!r}")
        if n.id in out:
            raise GraphError(f"duplicate node id {n.id!r}")
        out[n.id] = n
    return out


def _index_variables(variables: Iterable[Variable]) -> dict[str, Variable]:
    out: dict[str, Variable] = {}
    for v in variables:
        if not isinstance(v, Variable):
            raise GraphError(f"expected a Variable, got {v!r}")
        if v.name in out:
            raise GraphError(f"duplicate variable {v.name!r}")
        out[v.name] = v
    return out


def _check_structure(nodes: Iterable[Node], variables: Mapping[str, Variable]) -> None:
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


def _enum(cls: type[enum.StrEnum], value: Any, what: str) -> Any:
    try:
        return cls(value)
    except (ValueError, TypeError):
        raise GraphError(f"{what} must be one of {[m.value for m in cls]}, got {value!r}") from None


def _diff(old: Node, new: Node) -> str:
    a, b = old.to_json(), new.to_json()
    return ", ".join(f"{k}: {a[k]!r} -> {b[k]!r}" for k in a if a[k] != b[k])
