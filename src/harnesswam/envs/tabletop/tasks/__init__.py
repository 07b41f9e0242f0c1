"""The tabletop task registry: `TASKS` maps each versioned id to its `TaskDef`; `get_task(id)` resolves one.

A task id never changes meaning once published: new behaviour (other stages, plan, sampler, budget) is a new
version (`-v1`), and the old version stays registered.
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from types import MappingProxyType

from harnesswam.envs.tabletop.spec import FAMILIES
from harnesswam.envs.tabletop.tasks import counting, occlusion, sequence, transfer
from harnesswam.envs.tabletop.tasks.common import TabletopTask
from harnesswam.errors import UserError

__all__ = ["TASKS", "TabletopTask", "family_tasks", "get_task"]

TASKS: Mapping[str, TabletopTask] = MappingProxyType(
    {t.id: t for module in (transfer, occlusion, counting, sequence) for t in module.TASKS}
)


def get_task(task_id: str) -> TabletopTask:
    """The task registered under `task_id`; an unknown id raises UserError naming the nearest ids."""
    try:
        return TASKS[task_id]
    except KeyError:
        pass
    close = difflib.get_close_matches(task_id, list(TASKS), n=3, cutoff=0.4)
    hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else f"; known: {', '.join(TASKS)}"
    raise UserError(f"unknown task id {task_id!r}{hint}")


def family_tasks(family: str) -> tuple[TabletopTask, ...]:
    """Every registered task of `family`, in registry order."""
    if family not in FAMILIES:
        raise UserError(f"unknown task family {family!r}; choose one of {', '.join(FAMILIES)}")
    return tuple(t for t in TASKS.values() if t.family == family)
