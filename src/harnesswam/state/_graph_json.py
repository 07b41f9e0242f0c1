"""Strict readers of the raw plan (`harnesswam.plan/v1`) and graph (`harnesswam.graph/v1`) JSON formats.

Every problem raises `GraphError` (a `UserError`) whose message names the key, the index and the node id.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from harnesswam.state.graph import FORMAT, PLAN_FORMAT, GraphError, Node, TaskGraph, Variable

NODE_REQUIRED = ("id", "op", "args", "deps", "kind")
NODE_OPTIONAL = ("pre", "eff", "term", "rec", "required", "prompt", "budget", "origin")
VARIABLE_KEYS = ("name", "type", "description")
PLAN_KEYS = ("format", "instruction", "variables", "nodes")
GRAPH_KEYS = ("format", "instruction", "variables", "nodes", "status", "bindings", "superseded")


def parse_plan(plan: Any) -> TaskGraph:
    """A pending graph from a raw plan object (or its JSON text)."""
    data = _load(plan, "plan")
    _check_keys(data, required=("format", "nodes"), allowed=PLAN_KEYS, where="plan")
    _check_format(data["format"], PLAN_FORMAT, "plan")
    instruction = data.get("instruction", "")
    if not isinstance(instruction, str):
        raise GraphError(f"plan: instruction must be a string, got {instruction!r}")
    variables = _parse_variables(data.get("variables", []), "plan")
    nodes = _parse_nodes(data["nodes"], "plan")
    return TaskGraph(nodes, variables, instruction=instruction)


def parse_graph(data: Any) -> TaskGraph:
    """A graph with statuses, bindings and superseded nodes from its `to_json` form (or its JSON text)."""
    data = _load(data, "graph")
    _check_keys(data, required=GRAPH_KEYS, allowed=GRAPH_KEYS, where="graph")
    _check_format(data["format"], FORMAT, "graph")
    nodes = _parse_nodes(data["nodes"], "graph")
    status = _string_map(data["status"], "graph: status")
    ids = [n.id for n in nodes]
    missing = [nid for nid in ids if nid not in status]
    if missing:
        raise GraphError(f"graph: status is missing for node(s) {missing[:10]}")
    bindings = _string_map(data["bindings"], "graph: bindings")
    superseded = data["superseded"]
    if not isinstance(superseded, list) or not all(isinstance(s, str) for s in superseded):
        raise GraphError(f"graph: superseded must be a list of node ids, got {superseded!r}")
    return TaskGraph(
        nodes,
        _parse_variables(data["variables"], "graph"),
        bindings=bindings,
        status=status,
        instruction=_string(data["instruction"], "graph: instruction"),
        superseded=superseded,
    )


def _load(value: Any, what: str) -> Mapping[str, Any]:
    if isinstance(value, (str, bytes, bytearray)):
        try:
            value = json.loads(value)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise GraphError(f"{what}: not valid JSON ({exc})") from None
    if not isinstance(value, Mapping):
        raise GraphError(f"a {what} must be a JSON object, got {type(value).__name__}")
    return value


def _check_keys(data: Mapping[str, Any], required: tuple[str, ...], allowed: tuple[str, ...], where: str) -> None:
    unknown = [k for k in data if k not in allowed]
    if unknown:
        raise GraphError(f"{where}: unknown key(s) {unknown}; allowed keys are {list(allowed)}")
    missing = [k for k in required if k not in data]
    if missing:
        raise GraphError(f"{where}: missing required key(s) {missing}")


def _check_format(value: Any, expected: str, where: str) -> None:
    if value != expected:
        raise GraphError(f"{where}: format must be {expected!r}, got {value!r}")


def _parse_variables(value: Any, where: str) -> list[Variable]:
    if not isinstance(value, list):
        raise GraphError(f"{where}: variables must be a list, got {type(value).__name__}")
    out = []
    for i, item in enumerate(value):
        at = f"{where}: variables[{i}]"
        if not isinstance(item, Mapping):
            raise GraphError(f"{at} must be an object, got {type(item).__name__}")
        _check_keys(item, required=("name", "type"), allowed=VARIABLE_KEYS, where=at)
        out.append(Variable(item["name"], item["type"], item.get("description", "")))
    return out


def _parse_nodes(value: Any, where: str) -> list[Node]:
    if not isinstance(value, list):
        raise GraphError(f"{where}: nodes must be a list, got {type(value).__name__}")
    return [_parse_node(item, f"{where}: nodes[{i}]") for i, item in enumerate(value)]


def _parse_node(item: Any, at: str) -> Node:
    if not isinstance(item, Mapping):
        raise GraphError(f"{at} must be an object, got {type(item).__name__}")
    if isinstance(item.get("id"), str):
        at = f"{at} (id {item['id']!r})"
    _check_keys(item, required=NODE_REQUIRED, allowed=NODE_REQUIRED + NODE_OPTIONAL, where=at)
    fields = {k: item[k] for k in NODE_REQUIRED + NODE_OPTIONAL if k in item}
    for key in ("deps", "pre", "eff"):
        if key in fields and not isinstance(fields[key], list):
            raise GraphError(f"{at}: {key} must be a list of strings, got {fields[key]!r}")
    for key in ("deps", "pre", "eff"):
        if key in fields:
            fields[key] = tuple(fields[key])
    if not isinstance(fields["args"], Mapping):
        raise GraphError(f"{at}: args must be an object mapping roles to entities, got {fields['args']!r}")
    try:
        return Node(**fields)
    except GraphError as exc:
        raise GraphError(f"{at}: {exc}") from None


def _string_map(value: Any, what: str) -> dict[str, str]:
    if not isinstance(value, Mapping) or not all(isinstance(k, str) and isinstance(v, str) for k, v in value.items()):
        raise GraphError(f"{what} must be an object of strings, got {value!r}")
    return dict(value)


def _string(value: Any, what: str) -> str:
    if not isinstance(value, str):
        raise GraphError(f"{what} must be a string, got {value!r}")
    return value
