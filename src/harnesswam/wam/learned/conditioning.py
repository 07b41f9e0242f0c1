"""What the learned WAM is conditioned on (`Conditioning`); pure, so the command line builds without torch."""

from __future__ import annotations

import enum


class Conditioning(enum.StrEnum):
    """What the policy is conditioned on."""

    SKILL = "skill"  # subtask segments with their canonical prompts (HarnessWAM, WAM + Static Plan)
    TASK = "task"  # whole episodes with the global instruction (WAM + Whole Task)
