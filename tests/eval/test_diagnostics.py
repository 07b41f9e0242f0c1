"""Plan-level diagnostics: syntax, dependencies, binding and executability at raw, normalized, projected."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from harnesswam.eval.diagnostics import STAGES, aggregate, diagnose, normalize_plan, to_markdown
from harnesswam.skills.compiler import compile_plan
from harnesswam.skills.example_data import examples_dir
from harnesswam.skills.scene import SceneState

EXAMPLES = Path(str(examples_dir()))  # the shipped package data


@pytest.fixture
def scene() -> SceneState:
    return SceneState.load(EXAMPLES / "drawer_to_plate.scene.json")


@pytest.fixture
def reference() -> dict[str, Any]:
    return json.loads((EXAMPLES / "drawer_to_plate.reference.json").read_text())


@pytest.fixture
def proposed() -> dict[str, Any]:
    return json.loads((EXAMPLES / "drawer_to_plate.json").read_text())


def _scores(d: Any) -> dict[str, tuple[float, ...]]:
    return {s: tuple(getattr(d, s).to_json().values()) for s in STAGES}


def test_the_reference_scores_perfectly_at_every_stage(reference: dict[str, Any], scene: SceneState) -> None:
    assert _scores(diagnose(reference, reference, scene)) == {s: (1.0, 1.0, 1.0, 1.0) for s in STAGES}


def test_projection_fixes_what_normalization_cannot(
    proposed: dict[str, Any], reference: dict[str, Any], scene: SceneState
) -> None:
    d = diagnose(proposed, reference, scene)
    # the table of docs/formats.md ("On the shipped example"), figure for figure: (syntax, dependencies, binding,
    # executability). Normalization maps grab/put/shut and the aliases, but press_times is no WAM op and the open
    # is missing, so it recovers 2 of the 8 reference edges and 6 of the 10 motor argument slots.
    assert d.raw.to_json() == {"syntax": 0.0, "dependencies": 0.0, "binding": 0.0, "executability": 0.0}
    assert d.normalized.to_json() == {"syntax": 0.0, "dependencies": 0.25, "binding": 0.6, "executability": 0.0}
    assert d.projected.to_json() == {"syntax": 1.0, "dependencies": 1.0, "binding": 1.0, "executability": 1.0}


def test_normalization_changes_only_ops_and_safe_aliases(proposed: dict[str, Any], scene: SceneState) -> None:
    before = copy.deepcopy(proposed)
    out = normalize_plan(proposed, scene)
    assert proposed == before  # the input is not modified
    assert [n["op"] for n in out["nodes"]] == ["pick", "place", "close", "place", "press_times", "verify"]
    assert out["nodes"][0]["args"] == {"object": "red_cube"}
    assert out["nodes"][1]["args"]["relation"] == "in"  # a wrong relation is left for the projection
    assert [n["deps"] for n in out["nodes"]] == [n["deps"] for n in proposed["nodes"]]


def test_a_wrong_object_lowers_binding_only_where_it_is_wrong(reference: dict[str, Any], scene: SceneState) -> None:
    plan = copy.deepcopy(reference)
    plan["nodes"][4]["args"]["object"] = "red_cube"  # pick the wrong object (it is on the plate by then)
    plan["nodes"][5]["args"]["object"] = "red_cube"
    d = diagnose(plan, reference, scene)
    slots = sum(len([r for r in n["args"] if r != "relation"]) for n in reference["nodes"] if n["kind"] == "motor")
    assert d.raw.binding == pytest.approx((slots - 2) / slots)
    assert d.raw.syntax == 1.0 and d.raw.dependencies == 1.0


def test_a_cyclic_plan_scores_zero_syntax_and_dependencies(reference: dict[str, Any], scene: SceneState) -> None:
    plan = copy.deepcopy(reference)
    plan["nodes"][0]["deps"] = [plan["nodes"][-1]["id"]]
    d = diagnose(plan, reference, scene)
    for s in STAGES:
        assert getattr(d, s).syntax == 0.0 and getattr(d, s).dependencies == 0.0
        assert getattr(d, s).executability == 0.0
    assert d.raw.binding == 1.0  # the arguments themselves are right


def test_missing_edges_lower_dependencies_until_projection_adds_them(
    reference: dict[str, Any], scene: SceneState
) -> None:
    plan = copy.deepcopy(reference)
    for n in plan["nodes"]:
        n["deps"] = []
    d = diagnose(plan, reference, scene)
    assert d.raw.dependencies == 0.0 and d.raw.executability == 0.0  # it compiles only with inserted edges
    assert d.projected.executability == 1.0
    # the projection serializes the single arm's motor nodes in the simulated order, which here is the
    # reference's order (precondition-aware, ties in plan order), so every reference edge is restored
    assert d.projected.dependencies == 1.0
    result = compile_plan(plan, scene)
    serialized = [r for r in result.repairs if r.message.startswith("serialize single-arm motor order")]
    assert {r.node for r in serialized} == {"r5", "r8"}  # the other edges are implied by preconditions


def test_garbage_input_scores_zero(reference: dict[str, Any], scene: SceneState) -> None:
    d = diagnose({"nodes": "x"}, reference, scene)
    assert _scores(d) == {s: (0.0, 0.0, 0.0, 0.0) for s in STAGES}


def test_aggregate_and_markdown(proposed: dict[str, Any], reference: dict[str, Any], scene: SceneState) -> None:
    table = aggregate([diagnose(proposed, reference, scene), diagnose(reference, reference, scene)])
    assert table["projected"].executability == 1.0 and table["raw"].executability == 0.5
    text = to_markdown(table)
    assert "| + executable projection | 100.0 | 100.0 | 100.0 | 100.0 |" in text
    assert "| Raw plan | 50.0 |" in text


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        (lambda r: r["nodes"][0].update(op="grab"), "not a canonical"),
        (lambda r: r["nodes"][0].update(args={"target": "?d"}), "fully bound"),
        (lambda r: r.update(extra=1), "reference: extra: unknown key"),
        (
            lambda r: r["nodes"][0].update(deps=["r9"]),
            "reference: the dependencies form a cycle at node 'r1': r1 -> r9",
        ),
        (lambda r: r["nodes"][1].update(deps=["zz"]), "reference: node 'r2' depends on 'zz', which is no node"),
        (lambda r: r["nodes"][2].update(id="r1"), "reference: node id 'r1' is used more than once"),
    ],
)
def test_a_reference_must_be_canonical(
    change: Any, fragment: str, reference: dict[str, Any], scene: SceneState
) -> None:
    from harnesswam.errors import UserError

    change(reference)
    with pytest.raises(UserError, match=None) as info:
        diagnose(reference, reference, scene)
    assert fragment in str(info.value)
