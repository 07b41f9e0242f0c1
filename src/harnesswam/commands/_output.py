"""What commands print: strict JSON (no NaN or Infinity tokens; an undefined metric is null)."""

from __future__ import annotations

import json
import math
from typing import Any


def strict(value: Any) -> Any:
    """``value`` with every non-finite float (NaN, ±inf) replaced by None, containers copied."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict(v) for v in value]
    return value


def print_json(doc: Any) -> None:
    """Print ``doc`` as indented JSON that any strict parser accepts."""
    print(json.dumps(strict(doc), indent=2, allow_nan=False))
