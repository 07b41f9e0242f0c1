"""The progress estimator keys prompts in the form the capability profile compares them in."""

import pytest

from harnesswam.errors import UserError
from harnesswam.progress.text import canonical_prompt
from harnesswam.skills.capabilities import CapabilityProfile, normalize_prompt


@pytest.mark.parametrize(
    "prompt", ["Pick up the red cube.", "  pick up   the RED cube ", "pick up the red cube", "open the top drawer."]
)
def test_estimator_prompt_keys_agree_with_the_profile(prompt: str) -> None:
    assert canonical_prompt(prompt) == normalize_prompt(prompt)
    assert not canonical_prompt(prompt).endswith(".")


def test_a_canonical_prompt_with_a_final_period_maps_to_the_vocabulary_key() -> None:
    profile = CapabilityProfile.scripted_tabletop()
    rendered = profile.render_prompt("pick", {"object": "red_cube"})
    assert canonical_prompt(rendered + ".") == canonical_prompt(rendered)


def test_an_empty_prompt_is_an_error() -> None:
    with pytest.raises(UserError, match="empty"):
        canonical_prompt(" . ")
