"""The one place that imports optional heavy dependencies and says how to install a missing extra."""

import importlib
from types import ModuleType

from harnesswam.errors import MissingDependencyError


def require(module: str, extra: str) -> ModuleType:
    """Import `module` or raise an error naming the `pip install 'harnesswam[extra]'` line that provides it."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingDependencyError(
            f"{module!r} is not installed; it is needed here. Install it with: pip install 'harnesswam[{extra}]'"
        ) from exc
