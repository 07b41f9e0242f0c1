"""The task graph G = (V, E, X, beta) and its history invariance (paper eq. task_graph, eq. history_invariance).

Nodes are frozen definitions; the graph adds a status per node, declared symbolic variables and a partial
binding beta from variables to scene entities. A node that has *started* (running, done or failed) is part of the
physical history: its definition never changes, a done node never changes status, and a variable a started node
uses cannot be rebound. Every attempt to break this raises `HistoryInvarianceError`. Revisions replace only the
pending suffix (`replace_suffix`). Ordering is deterministic: nodes keep plan order, variables declaration order.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from harnesswam.state.nodes import (
    MAX_ID_LENGTH,
    VAR_REF,
    GraphError,
    HistoryInvarianceError,
    Node,
    NodeKind,
    NodeStatus,
    TransitionError,
    Variable,
    check_structure,
    diff,
    index_nodes,
    index_variables,
    is_ancestor,
    parse_enum,
)

__all__ = [
    "FORMAT",
    "MAX_ID_LENGTH",
    "PLAN_FORMAT",
    "VAR_REF",
    "GraphError",
    "HistoryInvarianceError",
    "Node",
    "NodeKind",
    "NodeStatus",
    "SuffixChange",
    "TaskGraph",
    "TransitionError",
    "Variable",
    "is_ancestor",
]

FORMAT = "harnesswam.graph/v1"
PLAN_FORMAT = "harnesswam.plan/v1"


@dataclass(frozen=True)
class SuffixChange:
    """What one `TaskGraph.replace_suffix` changed (ids in plan order)."""

    replaced: tuple[str, ...]  # pending nodes removed or redefined
    added: tuple[str, ...]  # new or redefined nodes of the suffix
    superseded: tuple[str, ...]  # failed nodes newly given up on
    unbound: tuple[str, ...]  # variables no longer declared, whose bindings were dropped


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
        self._nodes: dict[str, Node] = index_nodes(nodes)
        self._variables: dict[str, Variable] = index_variables(variables)
        self._check_structure(self._nodes.values())
        if not isinstance(instruction, str):
            raise GraphError(f"instruction must be a string, got {instruction!r}")
        self._instruction = instruction
        self._status: dict[str, NodeStatus] = {nid: NodeStatus.PENDING for nid in self._nodes}
        for nid, st in (status or {}).items():
            self._require(nid)
            self._status[nid] = parse_enum(NodeStatus, st, f"status of node {nid!r}")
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
    def instruction(self) -> str:
        """The task instruction x the plan was made for."""
        return self._instruction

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
    ) -> SuffixChange:
        """Replace every pending node by `nodes`; started nodes stay exactly as they are. Returns what changed.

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
                        f"{diff(started[n.id], n)}"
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
        check_structure(merged.values(), new_vars)
        old_pending = {nid: self._nodes[nid] for nid in self.pending()}
        change = SuffixChange(
            replaced=tuple(nid for nid, n in old_pending.items() if fresh.get(nid) != n),
            added=tuple(nid for nid, n in fresh.items() if old_pending.get(nid) != n),
            superseded=tuple(nid for nid in self._nodes if nid in new_superseded - self._superseded),
            unbound=tuple(v for v in self._bindings if v not in new_vars),
        )
        self._nodes = merged
        self._variables = new_vars
        self._status = {nid: self._status.get(nid, NodeStatus.PENDING) for nid in merged}
        self._bindings = {v: e for v, e in self._bindings.items() if v in new_vars}
        self._superseded = new_superseded
        return change

    def _revised_variables(self, started: Iterable[Node], variables: Iterable[Variable] | None) -> dict[str, Variable]:
        if variables is None:
            return dict(self._variables)
        new_vars = index_variables(variables)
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
        check_structure(nodes, self._variables)

    def _check_history_closed(self) -> None:
        for n in self._nodes.values():
            if self._status[n.id] is NodeStatus.PENDING:
                continue
            waiting = [d for d in n.deps if self._status[d] is not NodeStatus.DONE]
            if waiting:
                raise GraphError(f"node {n.id!r} is {self._status[n.id]} but its dependencies {waiting} are not done")
