"""Strict JSON readers shared by the state formats: exact key sets and list checks, errors of the caller's type."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def check_keys(data: Any, keys: tuple[str, ...], where: str, error: type[Exception]) -> None:
    """Require `data` to be an object with exactly `keys`; raise `error` naming unknown and missing keys."""
    if not isinstance(data, Mapping):
        raise error(f"{where} must be a JSON object, got {type(data).__name__}")
    unknown = [k for k in data if k not in keys]
    missing = [k for k in keys if k not in data]
    if unknown or missing:
        raise error(f"{where}: unknown key(s) {unknown}, missing key(s) {missing}; expected {list(keys)}")


def as_list(value: Any, where: str, error: type[Exception]) -> list[Any]:
    """Require `value` to be a JSON array."""
    if not isinstance(value, list):
        raise error(f"{where} must be a list, got {type(value).__name__}")
    return value
