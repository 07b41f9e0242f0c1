"""Normalization of operator expressions and safe aliasing of entity mentions."""

from __future__ import annotations

from collections import Counter
from typing import Any

import pytest

from harnesswam.skills.lexicon import (
    _PHRASES,
    OP_ALIASES,
    Resolution,
    canonical_ops,
    normalize_operator,
    resolve_entity,
)
from harnesswam.skills.scene import SceneState


@pytest.mark.parametrize(
    ("text", "op"),
    [
        ("grab", "pick"),
        ("grasp", "pick"),
        ("pick up", "pick"),
        ("Pick_Up", "pick"),
        ("take", "pick"),
        ("put", "place"),
        ("set down", "place"),
        ("drop on", "place"),
        ("pull out", "open"),
        ("slide open", "open"),
        ("shut", "close"),
        ("push the button", "press"),
        ("go-home", "go_home"),
        ("return home", "go_home"),
        ("look at", "observe"),
        ("find", "search"),
        ("bring", "transfer"),
        ("take out", "retrieve"),
        ("put away", "put_away"),
        ("PLACE", "place"),
        ("  open.  ", "open"),
    ],
)
def test_operator_expressions_map_to_canonical_ops(text: str, op: str) -> None:
    assert normalize_operator(text) == op


@pytest.mark.parametrize("text", ["teleport", "", "pick up and place", "grab grab", "p1ck"])
def test_unknown_operators_stay_unknown(text: str) -> None:
    assert normalize_operator(text) is None


def test_no_phrase_maps_to_two_ops_and_none_shadows_a_canonical_name() -> None:
    counts = Counter(p for phrases in _PHRASES.values() for p in phrases)
    assert [p for p, k in counts.items() if k > 1] == []
    names = {c.replace("_", " "): c for c in canonical_ops()}
    assert {p: op for p, op in OP_ALIASES.items() if p in names and names[p] != op} == {}
    assert set(OP_ALIASES.values()) <= canonical_ops()


@pytest.mark.parametrize(
    ("mention", "entity"),
    [
        ("the upper drawer", "top_drawer"),
        ("top drawer", "top_drawer"),
        ("the lowest drawer", "bottom_drawer"),
        ("middle-drawer", "middle_drawer"),
        ("the red cube", "red_cube"),
        ("the cube", "red_cube"),
        ("the red block", "red_cube"),
        ("the cylinder", "blue_cylinder"),
        ("the blue object", "blue_cylinder"),
        ("the dish", "plate"),
        ("counter", "table"),
        ("the switch", "button"),
    ],
)
def test_safe_aliases_resolve(mention: str, entity: str, scene: SceneState) -> None:
    match = resolve_entity(mention, scene)
    assert (match.status, match.entity) == (Resolution.ALIAS, entity)


def test_exact_ids_are_exact(scene: SceneState) -> None:
    assert resolve_entity("red_cube", scene).status is Resolution.EXACT


@pytest.mark.parametrize(
    ("mention", "candidates"),
    [
        ("the drawer", ("bottom_drawer", "middle_drawer", "top_drawer")),
        ("the object", ("blue_cylinder", "red_cube")),
        ("the container", ("bottom_drawer", "bowl", "middle_drawer", "top_drawer")),
    ],
)
def test_ambiguous_mentions_are_reported_with_candidates(
    mention: str, candidates: tuple[str, ...], scene: SceneState
) -> None:
    match = resolve_entity(mention, scene)
    assert match.status is Resolution.AMBIGUOUS and match.entity is None and match.candidates == candidates


def test_the_cube_is_ambiguous_when_two_cubes_exist(scene_json: dict[str, Any]) -> None:
    scene_json["entities"]["green_cube"] = {"type": "object", "attributes": {"color": "green", "shape": "cube"}}
    match = resolve_entity("the cube", SceneState.from_json(scene_json))
    assert match.status is Resolution.AMBIGUOUS and match.candidates == ("green_cube", "red_cube")


@pytest.mark.parametrize("mention", ["the green cube", "the fourth drawer", "the", "sofa", "the red drawer", "🙂"])
def test_unknown_mentions_stay_unknown(mention: str, scene: SceneState) -> None:
    match = resolve_entity(mention, scene)
    assert match.status is Resolution.UNKNOWN and match.entity is None


def test_a_position_word_for_a_drawer_that_is_absent_is_unknown(scene_json: dict[str, Any]) -> None:
    del scene_json["entities"]["top_drawer"]
    scene_json["relations"] = [r for r in scene_json["relations"] if r["object"] != "top_drawer"]
    assert resolve_entity("the upper drawer", SceneState.from_json(scene_json)).status is Resolution.UNKNOWN
