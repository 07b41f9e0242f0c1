"""Every published JSON Schema, by name: the plan formats (`skills.schema`) and the reasoner's (`manager.schema`).

`json_schema(name)` gives the draft 2020-12 schema (`harnesswam schema <name>` prints it; docs/schemas/ holds
copies that a test keeps in sync). The registry lives here so that `skills` never imports `manager`.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from pydantic import BaseModel

from harnesswam.errors import UserError
from harnesswam.manager import schema as reply
from harnesswam.skills import schema as plans
from harnesswam.types import DECISION_FORMAT

SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
PUBLISHED: Mapping[str, tuple[type[BaseModel], str]] = MappingProxyType(
    {
        **{name: (model, plans.FORMATS[name]) for name, model in plans.MODELS.items()},
        "decision": (reply.DecisionModel, DECISION_FORMAT),
        "verdict": (reply.GoalVerdictModel, reply.VERDICT_FORMAT),
        "initial_belief": (reply.InitialBeliefModel, reply.INITIAL_BELIEF_FORMAT),
    }
)
SCHEMA_NAMES = tuple(PUBLISHED)  # plan, scene, compiled, decision, verdict, initial_belief


def json_schema(name: str) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of one published format (see `SCHEMA_NAMES`)."""
    if name not in PUBLISHED:
        raise UserError(f"unknown schema {name!r}; choose one of {sorted(PUBLISHED)}")
    model, format_id = PUBLISHED[name]
    schema = _tighten(model.model_json_schema(mode="validation"))
    return {"$schema": SCHEMA_DIALECT, "$id": f"https://harnesswam.dev/schemas/{format_id}.json", **schema}


def _tighten(node: Any) -> Any:
    """Key-pattern maps as pydantic validates them: the pattern constrains every key (propertyNames)."""
    if isinstance(node, list):
        return [_tighten(x) for x in node]
    if not isinstance(node, dict):
        return node
    out = {k: _tighten(v) for k, v in node.items()}
    patterns = out.get("patternProperties")
    if isinstance(patterns, dict) and len(patterns) == 1:
        ((pattern, value),) = patterns.items()
        del out["patternProperties"]
        out["propertyNames"] = {**out.get("propertyNames", {}), "pattern": pattern}
        out["additionalProperties"] = value
    return out
