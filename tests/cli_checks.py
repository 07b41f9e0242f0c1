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


def default_signals() -> None:
    """`preexec_fn` for a CLI subprocess a test interrupts: SIGINT and SIGTERM unblocked and at their defaults, as a
    shell gives them. A child inherits the test process's dispositions and mask, and a test worker may hold SIGINT
    ignored or blocked (then Python installs no KeyboardInterrupt handler and the signal never arrives)."""
    import signal

    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
