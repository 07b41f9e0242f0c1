"""Checks shared by the command-line tests: one-line errors and strict JSON."""

from __future__ import annotations

import json
from typing import Any

import pytest


def one_line_error(capsys: pytest.CaptureFixture[str], *words: str) -> str:
    """Assert the command printed nothing on stdout and exactly one `harnesswam: error: ...` line (no traceback, no
    advice to load unsafely) containing every one of `words` on stderr; return that line."""
    captured = capsys.readouterr()
    assert captured.out == "", "no partial output"
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("harnesswam: error: "), captured.err
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert "Traceback" not in captured.err and "weights_only" not in lines[0]
    return lines[0]


def _reject_constant(token: str) -> None:
    raise AssertionError(f"{token} is not JSON")


def strict_json(text: str) -> Any:
    """Parse JSON as a strict parser would: NaN and Infinity are errors."""
    return json.loads(text, parse_constant=_reject_constant)
