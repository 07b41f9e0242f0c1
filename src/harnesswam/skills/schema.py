"""Pydantic models of the plan, scene and compiled formats: the one source of truth for their validation.

`MODELS`/`FORMATS` name them for `harnesswam.schemas`, which publishes every JSON Schema (the reasoner's formats
come from `harnesswam.manager.schema`). `first_error` turns a validation error into one line with its JSON path.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Annotated, Any
from typing import Literal as L

from pydantic import BaseModel, ConfigDict, Field, RootModel, StringConstraints, ValidationError, model_validator

from harnesswam.skills.ontology import EntityType
from harnesswam.skills.results import COMPILED_FORMAT, RepairKind, ViolationCode
from harnesswam.state.graph import PLAN_FORMAT

SCENE_FORMAT = "harnesswam.scene/v1"
MAX_NODES = 100_000

# Patterns end in (?!\n)$ so that Python's `$` (which also matches before a final newline) and ECMA's agree.
NodeId = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.:/\-]*(?!\n)$", max_length=128)]
VarName = Annotated[str, StringConstraints(pattern=r"^[A-Za-z_][A-Za-z0-9_]*(?!\n)$", max_length=64)]
EntityId = Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_]*(?!\n)$", max_length=64)]
Role = Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_]*(?!\n)$", max_length=64)]
_ARG = r"^(?:\?[A-Za-z_][A-Za-z0-9_]*|[^?\s][\s\S]*)(?!\n)$"  # a ?variable, or text not starting with ? or space
ArgValue = Annotated[str, StringConstraints(pattern=_ARG, max_length=200)]
Text = Annotated[str, StringConstraints(max_length=10_000)]
Condition = Annotated[str, StringConstraints(pattern=r"\S", max_length=500)]
Op = Annotated[str, StringConstraints(pattern=r"\S", max_length=200)]
_ORIGIN = r"^(plan|expanded:[A-Za-z0-9][A-Za-z0-9_.:/\-]*|repair:[a-z_]+)(?!\n)$"
Origin = Annotated[str, StringConstraints(pattern=_ORIGIN)]
TypeName = L[tuple(t.value for t in EntityType)]  # type: ignore[valid-type]
_Int = Annotated[int, Field(ge=-(10**9), le=10**9)]
StateValue = bool | _Int | Annotated[str, StringConstraints(max_length=200)] | None


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, regex_engine="python-re")


class VariableModel(_Strict):
    """A symbolic variable: an entity not yet identified."""

    name: VarName
    type: TypeName
    description: Text = ""


class PlanNodeModel(_Strict):
    """One node of a raw plan."""

    id: NodeId
    op: Op
    args: dict[Role, ArgValue]
    deps: Annotated[list[NodeId], Field(json_schema_extra={"uniqueItems": True})]
    kind: L["motor", "cognitive"]
    pre: list[Condition] = Field(default_factory=list)
    eff: list[Condition] = Field(default_factory=list)
    term: Text = ""
    rec: Text = ""
    required: bool = True
    prompt: Text | None = None
    budget: Annotated[int, Field(ge=1, le=10**9)] | None = None
    origin: Origin = "plan"

    @model_validator(mode="after")
    def _deps_unique(self) -> PlanNodeModel:
        if len(set(self.deps)) != len(self.deps):
            raise ValueError(f"deps of node {self.id!r} list a node twice")
        if self.id in self.deps:
            raise ValueError(f"node {self.id!r} depends on itself")
        return self


class PlanModel(_Strict):
    """A raw plan (harnesswam.plan/v1): what a reasoner proposes; also the format of reference decompositions."""

    format: L[PLAN_FORMAT]
    instruction: Text = ""
    variables: Annotated[list[VariableModel], Field(max_length=1000)] = Field(default_factory=list)
    nodes: Annotated[list[PlanNodeModel], Field(max_length=MAX_NODES)]


class EntityModel(_Strict):
    """One scene entity: its type, state (null = unknown) and attributes."""

    type: TypeName
    state: dict[Role, StateValue] = Field(default_factory=dict)
    attributes: dict[Role, StateValue] = Field(default_factory=dict)


class RelationModel(_Strict):
    """A relation believed true."""

    predicate: L["in", "on"]
    subject: EntityId
    object: EntityId


class SceneModel(_Strict):
    """The scene state (harnesswam.scene/v1) a plan is checked against."""

    format: L[SCENE_FORMAT]
    entities: Annotated[dict[EntityId, EntityModel], Field(max_length=10_000)]
    relations: Annotated[list[RelationModel], Field(max_length=100_000)] = Field(default_factory=list)
    holding: EntityId | None = None
    bindings: dict[VarName, EntityId | None] = Field(default_factory=dict)


class CompiledNodeModel(PlanNodeModel):
    """A canonical node of a compiled plan: every field present."""

    pre: list[Condition]
    eff: list[Condition]
    term: Text
    rec: Text
    required: bool
    prompt: Text | None
    budget: Annotated[int, Field(ge=1, le=10**9)] | None
    origin: Origin


class RepairModel(_Strict):
    kind: L[tuple(k.value for k in RepairKind)]  # type: ignore[valid-type]
    node: NodeId
    message: str


class AssumptionModel(_Strict):
    node: NodeId
    condition: str
    message: str


class ViolationModel(_Strict):
    code: L[tuple(c.value for c in ViolationCode)]  # type: ignore[valid-type]
    node: str | None
    message: str


class ExecutableModel(_Strict):
    """An executable compiled plan."""

    format: L[COMPILED_FORMAT]
    status: L["executable"]
    instruction: Text
    profile: str
    variables: list[VariableModel]
    nodes: list[CompiledNodeModel]
    repairs: list[RepairModel]
    assumptions: list[AssumptionModel]


class InfeasibleModel(_Strict):
    """The infeasible verdict with its violations."""

    format: L[COMPILED_FORMAT]
    status: L["infeasible"]
    instruction: str
    profile: str
    violations: Annotated[list[ViolationModel], Field(min_length=1)]


class CompiledModel(RootModel[Annotated[ExecutableModel | InfeasibleModel, Field(discriminator="status")]]):
    """A compiled plan (harnesswam.compiled/v1): executable, or infeasible with violations."""


MODELS: Mapping[str, type[BaseModel]] = MappingProxyType(
    {"plan": PlanModel, "scene": SceneModel, "compiled": CompiledModel}
)
FORMATS: Mapping[str, str] = MappingProxyType({"plan": PLAN_FORMAT, "scene": SCENE_FORMAT, "compiled": COMPILED_FORMAT})


def first_error(exc: ValidationError) -> str:
    """The first validation error as 'path: message' (path in JSON notation, e.g. nodes[3].args.object)."""
    err = exc.errors(include_url=False)[0]
    path, loc = "", err["loc"]
    in_union = bool(loc) and isinstance(loc[-1], str) and loc[-1] in _UNION_TAGS
    for part in loc:
        if isinstance(part, int):
            path += f"[{part}]"
        elif part not in _UNION_TAGS:
            path += f".{part}" if path else str(part)
    message = err["msg"]
    if in_union and err["type"] != "missing":
        message = "value of a type or size not allowed here"
    elif err["type"] == "extra_forbidden":
        message = "unknown key"
    elif err["type"] == "missing":
        message = "missing required key"
    elif err["type"] == "string_pattern_mismatch":
        message = _PATTERN_WORDS.get(str(err.get("ctx", {}).get("pattern")), "not a value allowed here")
    shown = repr(err.get("input"))
    shown = shown if len(shown) <= 60 else shown[:57] + "..."
    detail = "" if err["type"] == "missing" else f" (got {shown})"
    return f"{path or '<document>'}: {message}{detail}"


_PATTERN_WORDS: Mapping[str, str] = MappingProxyType(
    {
        NodeId.__metadata__[0].pattern: "an id is letters, digits and _ . : / -, starting with a letter or digit",
        VarName.__metadata__[0].pattern: "a variable name is letters, digits and _, not starting with a digit",
        EntityId.__metadata__[
            0
        ].pattern: "an entity id or role is lowercase letters, digits and _, starting with a letter",
        _ARG: "an argument is an entity mention (not starting with a space or '?') or a ?variable (letters, digits, _)",
        r"\S": "must not be empty or only spaces",
        _ORIGIN: "origin is 'plan', 'expanded:<node id>' or 'repair:<repair kind>'",
    }
)
_UNION_TAGS = frozenset(
    {
        "bool",
        "int",
        "str",
        "float",
        "none",
        "constrained-str",
        "function-after[_deps_unique()]",
        "list[constrained-str]",
        "executable",
        "infeasible",
    }
)


def validate(name: str, data: Any) -> BaseModel:
    """Validate a JSON-like value against format `name`; raises ValidationError."""
    return MODELS[name].model_validate(data)
