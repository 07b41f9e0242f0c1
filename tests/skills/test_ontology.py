"""The shipped ontology: at least 20 primitives over all six families, consistent with the profile."""

from __future__ import annotations

import pytest

from harnesswam.errors import UserError
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.skills.compiler import check_profile
from harnesswam.skills.composites import COMPOSITES
from harnesswam.skills.ontology import EntityType, Family, Trait, has_trait, ontology, relation_for


def test_twenty_primitives_over_six_families() -> None:
    o = ontology()
    assert len(o.primitives) >= 20
    assert all(o.by_family(f) for f in Family)


def test_primitive_conditions_only_use_their_roles() -> None:
    for p in ontology().primitives.values():
        for lit in (*p.pre, *p.eff):
            assert set(lit.entity_args()) <= set(p.roles), (p.name, str(lit))


def test_cognitive_ops_are_separate_and_never_in_a_profile() -> None:
    o = ontology()
    assert {"observe", "verify", "search", "bind", "count", "remember"} <= set(o.cognitive)
    assert not set(o.cognitive) & set(o.primitives)
    assert not set(o.cognitive) & set(CapabilityProfile.scripted_tabletop().primitives)


def test_composites_expand_into_known_operations() -> None:
    o = ontology()
    args = {"object": "red_cube", "target": "top_drawer", "source": "top_drawer", "times": "3"}
    for c in COMPOSITES.values():
        steps = c.expand({r: args[r] for r in c.roles})
        assert steps and all(s.op in o.primitives or s.op in o.cognitive for s in steps)
    assert [s.op for s in COMPOSITES["put_away"].expand(args)] == ["open", "pick", "place", "close"]


def test_type_traits() -> None:
    assert has_trait(EntityType.DRAWER, Trait.OPENABLE) and not has_trait(EntityType.BOWL, Trait.OPENABLE)
    assert [
        relation_for(t)
        for t in (
            EntityType.PLATE,
            EntityType.TABLE,
            EntityType.BOWL,
            EntityType.BIN,
            EntityType.DRAWER,
            EntityType.BUTTON,
        )
    ] == ["on", "on", "in", "in", "in", None]


def test_the_shipped_profile_matches_the_ontology() -> None:
    check_profile(CapabilityProfile.scripted_tabletop())


def test_a_profile_with_an_unknown_primitive_or_role_is_rejected() -> None:
    base = CapabilityProfile.scripted_tabletop().to_json()
    with pytest.raises(UserError, match="'wave' is not a primitive"):
        check_profile(CapabilityProfile.from_json({**base, "primitives": {"wave": {"prompt": "wave"}}}))
    with pytest.raises(UserError, match="unknown roles"):
        check_profile(CapabilityProfile.from_json({**base, "primitives": {"pick": {"prompt": "pick {thing}"}}}))
