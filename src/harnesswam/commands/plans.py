"""Plan commands: `compile` (the projection), `schema` (the published JSON Schemas), `demo` (an example)."""

from __future__ import annotations

import enum
from pathlib import Path
from typing import Annotated, Any

import typer

from harnesswam.commands._output import print_json
from harnesswam.errors import UserError
from harnesswam.schemas import SCHEMA_NAMES

SchemaName = enum.StrEnum("SchemaName", {name: name for name in SCHEMA_NAMES})  # the published formats, for --help

EXIT_INFEASIBLE = 3


def register(app: typer.Typer) -> None:
    """Add this area's commands to `app`."""
    app.command(
        "compile",
        help="Project a raw plan onto a WAM's executable space (exit 0 executable, 3 infeasible, 2 invalid input).",
    )(compile_command)
    app.command(
        "schema",
        help="Print the JSON Schema of a published format (plan, scene, compiled, decision, verdict, initial_belief).",
    )(schema_command)
    app.command("demo", help="Compile an example plan against its scene and print the result.")(demo_command)
    app.command("diagnose", help="Plan-level diagnostics of a plan against a reference decomposition.")(
        diagnose_command
    )


def compile_command(
    plan: Annotated[Path, typer.Argument(help="raw plan JSON (harnesswam.plan/v1)")],
    scene: Annotated[Path, typer.Option("--scene", help="scene state JSON (harnesswam.scene/v1)")],
    capabilities: Annotated[Path | None, typer.Option("--capabilities", help="capability profile JSON")] = None,
) -> None:
    """Print the compiled plan, or the infeasible verdict, as JSON."""
    from harnesswam.skills.compiler import compile_plan
    from harnesswam.skills.scene import SceneState, read_json

    profile = _profile(capabilities)
    state = SceneState.load(scene)
    result = compile_plan(read_json(plan, "plan"), state, profile)
    if not result.executable and result.invalid_input:
        first = result.violations[0]
        more = f" (and {len(result.violations) - 1} more)" if len(result.violations) > 1 else ""
        raise UserError(f"{plan}: invalid plan: {first.code.value}: {first.message}{more}")
    print_json(result.to_json())
    if not result.executable:
        raise typer.Exit(EXIT_INFEASIBLE)


def schema_command(name: Annotated[SchemaName, typer.Argument(help="The format.")]) -> None:
    """Print one JSON Schema."""
    from harnesswam.schemas import json_schema

    print_json(json_schema(name.value))


def demo_command(
    example: Annotated[str, typer.Option("--example", help="name of a shipped example plan")] = "drawer_to_plate",
) -> None:
    """Compile the shipped example `<example>` against its scene: a summary, then the JSON."""
    from harnesswam.skills.compiler import compile_plan
    from harnesswam.skills.example_data import load_example
    from harnesswam.skills.scene import SceneState

    plan = load_example(example, "plan")
    scene = SceneState.from_json(load_example(example, "scene"), source=f"example {example} (scene)")
    result = compile_plan(plan, scene)
    print(f"instruction: {plan.get('instruction', '')}")
    print(f"raw plan: {len(plan.get('nodes', []))} node(s), ops {[n.get('op') for n in plan.get('nodes', [])]}")
    for line in summary(result):
        print(line)
    print_json(result.to_json())
    if not result.executable:
        raise typer.Exit(EXIT_INFEASIBLE)


def diagnose_command(
    plan: Annotated[Path, typer.Argument(help="raw plan JSON")],
    reference: Annotated[Path, typer.Option("--reference", help="reference decomposition (raw-plan JSON)")],
    scene: Annotated[Path, typer.Option("--scene", help="scene state JSON")],
    capabilities: Annotated[Path | None, typer.Option("--capabilities", help="capability profile JSON")] = None,
) -> None:
    """Print syntax, dependency, binding and executability scores at the three stages as JSON."""
    from harnesswam.eval.diagnostics import diagnose
    from harnesswam.skills.scene import SceneState, read_json

    result = diagnose(
        read_json(plan, "plan"), read_json(reference, "reference"), SceneState.load(scene), _profile(capabilities)
    )
    print_json(result.to_json())


def summary(result: Any) -> list[str]:
    """Readable lines describing a compile result."""
    if not result.executable:
        return [
            "verdict: INFEASIBLE",
            *(f"  violation {v.code.value} at {v.node}: {v.message}" for v in result.violations),
        ]
    lines = [f"verdict: EXECUTABLE ({len(result.nodes)} node(s) for profile {result.profile!r})"]
    for n in result.nodes:
        shown = n.prompt if n.prompt is not None else f"<{n.kind} {n.op} {dict(n.args)}>"
        lines.append(f"  {n.id:<14} {shown}  [deps {list(n.deps)}; {n.origin}]")
    lines += [f"  repair {r.kind.value} at {r.node}: {r.message}" for r in result.repairs]
    lines += [f"  assumption at {a.node}: {a.message}" for a in result.assumptions]
    return lines


def _profile(path: Path | None) -> Any:
    from harnesswam.skills.capabilities import CapabilityProfile

    return CapabilityProfile.load(path) if path is not None else CapabilityProfile.scripted_tabletop()
