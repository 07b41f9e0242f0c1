"""The published JSON Schemas: every name resolves, each is a valid draft 2020-12 schema, docs/schemas/ is current."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from jsonschema import Draft202012Validator

from harnesswam.cli import main
from harnesswam.errors import UserError
from harnesswam.schemas import SCHEMA_NAMES, json_schema

DOCS = Path(__file__).resolve().parents[1] / "docs" / "schemas"
REGENERATE = f"for n in {' '.join(SCHEMA_NAMES)}; do harnesswam schema $n > docs/schemas/$n.json; done"


@pytest.mark.parametrize("name", SCHEMA_NAMES)
def test_docs_schemas_match_the_cli(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["schema", name]) == 0
    printed = json.loads(capsys.readouterr().out)
    Draft202012Validator.check_schema(printed)
    stored = json.loads((DOCS / f"{name}.json").read_text())
    assert printed == stored, f"docs/schemas/{name}.json is stale; regenerate with: {REGENERATE}"


def test_every_stored_schema_is_published() -> None:
    assert sorted(p.stem for p in DOCS.glob("*.json")) == sorted(SCHEMA_NAMES)


def test_unknown_schema_name() -> None:
    with pytest.raises(UserError, match="unknown schema 'graph'"):
        json_schema("graph")
