"""The tabletop suite's scripted skill executor: an oracle behind the `wam.base.WAM` protocol (see `scripted`).

It lives with the suite because it reads the suite's simulator truth through the `TabletopPrivileged` handle it is
constructed with; `harnesswam.wam` holds the protocol and the env-independent backends and imports nothing here.
"""

from harnesswam.envs.tabletop.executor.scripted import (
    DEFAULT_HORIZON,
    FAILURE_KINDS,
    PHASES,
    STALL_STEPS,
    FailureConfig,
    ScriptedExecutor,
    SkillStatus,
)

__all__ = [
    "DEFAULT_HORIZON",
    "FAILURE_KINDS",
    "PHASES",
    "STALL_STEPS",
    "FailureConfig",
    "ScriptedExecutor",
    "SkillStatus",
]
