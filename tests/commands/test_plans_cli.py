"""`harnesswam compile | schema | demo | diagnose`: exit codes 0 / 2 / 3, JSON output, one-line errors."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from cli_checks import one_line_error
from harnesswam.cli import main
from harnesswam.skills.example_data import examples_dir

EXAMPLES = Path(str(examples_dir()))  # the shipped package data
SCENE = EXAMPLES / "drawer_to_plate.scene.json"
PLAN = EXAMPLES / "drawer_to_plate.json"


def _write(tmp_path: Path, name: str, data: Any) -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data), encoding="utf-8")
    return path


def _node(nid: str, op: str, args: dict[str, str], deps: list[str] | None = None, **extra: Any) -> dict[str, Any]:
    return {"id": nid, "op": op, "args": args, "deps": deps or [], "kind": "motor", **extra}


def _plan(*nodes: dict[str, Any]) -> dict[str, Any]:
    return {"format": "harnesswam.plan/v1", "instruction": "t", "variables": [], "nodes": list(nodes)}


def test_compile_executable(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compile", str(PLAN), "--scene", str(SCENE)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "executable"
    assert [n["prompt"] for n in out["nodes"]][:3] == [
        "open the top drawer",
        "pick up the red cube",
        "place the red cube on the plate",
    ]


def test_compile_infeasible_exits_3_with_violations(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan = _write(tmp_path, "p.json", _plan(_node("n1", "pour", {"object": "red_cube", "target": "bowl"})))
    assert main(["compile", str(plan), "--scene", str(SCENE)]) == 3
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "infeasible" and [v["code"] for v in out["violations"]] == ["unsupported_operator"]


def test_compile_with_a_capability_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    caps = {
        "format": "harnesswam.capabilities/v1",
        "name": "pourer",
        "primitives": {
            "pick": {"prompt": "grasp the {object}"},
            "pour": {"prompt": "pour the {object} into the {target}"},
        },
    }
    plan = _write(tmp_path, "p.json", _plan(_node("n1", "pour", {"object": "blue_cylinder", "target": "bowl"})))
    assert (
        main(["compile", str(plan), "--scene", str(SCENE), "--capabilities", str(_write(tmp_path, "c.json", caps))])
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert [n["prompt"] for n in out["nodes"]] == ["grasp the blue cylinder", "pour the blue cylinder into the bowl"]


DEEP = "[" * 50_000 + "]" * 50_000
BAD_PLANS = {
    "not_json": ("{nodes: [", "not valid JSON"),
    "deep": (DEEP, "nested too deeply"),
    "huge_int": (
        '{"format": "harnesswam.plan/v1", "nodes": [], "x": ' + "9" * 6000 + "}",
        "p.json: an integer with more than 4300 digits at line 1; numbers this long are not allowed",
    ),
    "duplicate_key": (
        '{"format": "harnesswam.plan/v1", "nodes": [{"id": "a", "id": "b", "op": "go_home"}]}',
        "p.json: nodes[0]: duplicate key 'id'",
    ),
    "wrong_type": (_plan(_node("n1", "pick", {"object": 7})), "nodes[0].args.object"),
    "missing_field": (
        {"format": "harnesswam.plan/v1", "nodes": [{"id": "n1", "op": "pick", "args": {}, "deps": []}]},
        "nodes[0].kind: missing required key",
    ),
    "unknown_key": ({**_plan(_node("n1", "go_home", {})), "plan_id": 3}, "plan_id: unknown key"),
    "bad_format": ({**_plan(_node("n1", "go_home", {})), "format": "plan/v9"}, "format"),
    "cycle": (_plan(_node("a", "go_home", {}, ["b"]), _node("b", "go_home", {}, ["a"])), "cycle"),
    "missing_dep": (_plan(_node("a", "go_home", {}, ["ghost"])), "missing_dependency"),
    "duplicate": (_plan(_node("a", "go_home", {}), _node("a", "go_home", {})), "duplicate_node"),
    "odd_unicode_id": (
        _plan(_node("n\u00e9\u200b", "go_home", {})),
        "nodes[0].id: an id is letters, digits and _ . : / -, starting with a letter or digit (got",
    ),
    "huge_budget": (_plan(_node("n1", "go_home", {}, budget=10**30)), "nodes[0].budget"),
    "float_for_bool": (_plan(_node("n1", "go_home", {}, required=1.0)), "nodes[0].required"),
    "top_level_list": ([1, 2, 3], "<document>"),
}


@pytest.mark.parametrize("case", list(BAD_PLANS))
def test_bad_plans_exit_2_with_one_line(case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data, fragment = BAD_PLANS[case]
    plan = _write(tmp_path, "p.json", data)
    assert main(["compile", str(plan), "--scene", str(SCENE)]) == 2
    one_line_error(capsys, fragment)


def test_odd_unicode_in_values_is_just_an_unknown_entity(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan = _write(tmp_path, "p.json", _plan(_node("n1", "pick", {"object": "r\u0000ed \U0001f9ca cube\u202e"})))
    assert main(["compile", str(plan), "--scene", str(SCENE)]) == 3
    out = json.loads(capsys.readouterr().out)
    assert out["violations"][0]["code"] == "unknown_entity"


@pytest.mark.parametrize(
    ("scene", "fragment"),
    [
        ({"format": "harnesswam.scene/v1", "entities": {"x": {"type": "sofa"}}}, "entities.x.type"),
        ("[", "not valid JSON"),
    ],
)
def test_bad_scene_exits_2(scene: Any, fragment: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compile", str(PLAN), "--scene", str(_write(tmp_path, "s.json", scene))]) == 2
    one_line_error(capsys, fragment)


def test_missing_files_and_bad_profile_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compile", str(tmp_path / "none.json"), "--scene", str(SCENE)]) == 2
    one_line_error(capsys, "not found")
    caps = _write(
        tmp_path,
        "c.json",
        {"format": "harnesswam.capabilities/v1", "name": "x", "primitives": {"fly": {"prompt": "fly"}}},
    )
    assert main(["compile", str(PLAN), "--scene", str(SCENE), "--capabilities", str(caps)]) == 2
    one_line_error(capsys, "'fly' is not a primitive")


def test_a_10000_node_plan_compiles(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    nodes, prev = [], []
    for i in range(2500):
        for op, args in (
            (
                ("open", {"target": "middle_drawer"}),
                ("pick", {"object": "blue_cylinder"}),
                ("place", {"object": "blue_cylinder", "target": "middle_drawer"}),
                ("close", {"target": "middle_drawer"}),
            )
            if i % 2 == 0
            else (
                ("open", {"target": "middle_drawer"}),
                ("pick", {"object": "blue_cylinder"}),
                ("place", {"object": "blue_cylinder", "target": "plate"}),
                ("close", {"target": "middle_drawer"}),
            )
        ):
            nid = f"n{len(nodes)}"
            nodes.append(_node(nid, op, args, prev))
            prev = [nid]
    plan = _write(tmp_path, "big.json", _plan(*nodes))
    assert main(["compile", str(plan), "--scene", str(SCENE)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["nodes"]) == 10_000 and out["repairs"] == []


def test_schema_command(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["schema", "compiled"]) == 0
    assert json.loads(capsys.readouterr().out)["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert main(["schema", "graph"]) == 2
    one_line_error(capsys, "'graph' is not one of 'plan', 'scene', 'compiled', 'decision'")


def test_demo_prints_a_summary_and_the_compiled_plan(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo"]) == 0
    out = capsys.readouterr().out
    assert "verdict: EXECUTABLE" in out and "repair insert_open at n1.open" in out
    compiled = json.loads(out[out.index("\n{") + 1 :])
    assert compiled["status"] == "executable"
    assert main(["demo", "--example", "nope"]) == 2
    one_line_error(capsys, "no example 'nope'")


def test_diagnose_command(capsys: pytest.CaptureFixture[str]) -> None:
    ref = EXAMPLES / "drawer_to_plate.reference.json"
    assert main(["diagnose", str(PLAN), "--reference", str(ref), "--scene", str(SCENE)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["projected"] == {"syntax": 1.0, "dependencies": 1.0, "binding": 1.0, "executability": 1.0}
    assert out["raw"]["executability"] == 0.0
    assert main(["diagnose", str(PLAN), "--reference", str(PLAN), "--scene", str(SCENE)]) == 2
    one_line_error(capsys, "reference")


def test_demo_works_from_an_installed_copy_outside_the_source_tree(tmp_path: Path) -> None:
    import shutil
    import subprocess
    import sys

    import harnesswam

    site = tmp_path / "site"
    shutil.copytree(Path(harnesswam.__file__).parent, site / "harnesswam", ignore=shutil.ignore_patterns("__pycache__"))
    code = (
        f"import sys; sys.path.insert(0, {str(site)!r}); import harnesswam; "
        f"assert harnesswam.__file__.startswith({str(site)!r}), harnesswam.__file__; "
        "from harnesswam.cli import main; raise SystemExit(main(['demo', '--example', 'find_the_cube']))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "verdict: EXECUTABLE" in out.stdout
