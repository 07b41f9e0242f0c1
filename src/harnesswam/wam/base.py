"""The WAM protocol: a black-box local skill policy conditioned on a prompt."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from harnesswam.types import ActionChunk, Observation


@runtime_checkable
class WAM(Protocol):
    """A finite-horizon policy: `reset(prompt)` starts a skill, `infer(obs)` returns the next action chunk."""

    @property
    def metadata(self) -> dict[str, Any]:
        """Backend facts (name, action horizon, action dimension, camera keys)."""
        ...

    def reset(self, prompt: str) -> None:
        """Clear local state and condition the policy on the local skill instruction `prompt`."""
        ...

    def infer(self, obs: Observation) -> ActionChunk:
        """The next H actions for the current observation."""
        ...
