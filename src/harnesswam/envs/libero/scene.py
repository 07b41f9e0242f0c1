"""The entities of a LIBERO scene as a Task Manager names them, and the place each one stands for.

BDDL names carry an instance suffix (``alphabet_soup_1``) and containers are regions of fixtures
(``basket_1_contain_region``, ``white_cabinet_1_bottom_region``). The harness names an entity by its words without
the suffix when it is the only one of its kind (``alphabet_soup``; ``moka_pot_1`` and ``moka_pot_2`` keep theirs),
a cabinet's drawer region by its position (``bottom_drawer``), and gives each a type of the skill ontology:

| BDDL category | entity type | relation of a placement |
|---|---|---|
| basket | bowl (an open container) | in (its ``contain_region``) |
| plate | plate | on |
| microwave | drawer (an openable container) | in (its ``heating_region``) |
| a cabinet's ``<pos>_region`` | drawer | in |
| anything else movable (cans, boxes, mugs, bowls, books, pots) | object | on (stacking) |

The table is the published knowledge of the suite (what a cell would publish about its furniture and objects), not
episode state: it reads only the BDDL problem, never the simulator.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from harnesswam.envs.libero.bddl import BddlProblem
from harnesswam.skills.ontology import EntityType

_SUFFIX = re.compile(r"_\d+$")
_DRAWER_REGION = re.compile(r"^(?P<fixture>\w+_cabinet_\d+)_(?P<pos>top|middle|bottom)_region$")
CATEGORY_TYPES: Mapping[str, EntityType] = MappingProxyType(
    {"basket": EntityType.BOWL, "plate": EntityType.PLATE, "microwave": EntityType.DRAWER}
)
CONTAINER_REGIONS: Mapping[str, str] = MappingProxyType({"basket": "contain_region", "microwave": "heating_region"})
# The words LIBERO's instructions use for a category where they are not its own (a detector's label set: what the
# labelled oracle perception names an entity); any other category is named by its words (``alphabet_soup`` ->
# "alphabet soup"), a drawer by its id's ("bottom drawer").
CATEGORY_NAMES: Mapping[str, str] = MappingProxyType(
    {
        "porcelain_mug": "white mug",
        "white_yellow_mug": "yellow and white mug",
        "red_coffee_mug": "red mug",
        "akita_black_bowl": "black bowl",
        "cream_cheese": "cream cheese box",
        "black_book": "book",
        "desk_caddy": "caddy",
        "flat_stove": "stove",
        "white_cabinet": "cabinet",
        "wooden_cabinet": "cabinet",
    }
)


@dataclass(frozen=True)
class Entity:
    """One entity the harness can name: its id, type, and the BDDL names behind it."""

    id: str
    type: EntityType
    bddl: str  # the object or fixture (for a drawer: the cabinet) it belongs to
    region: str | None = None  # the BDDL region a placement "in" it targets (containers, drawers)
    name: str = ""  # the words it is named by (`CATEGORY_NAMES`)


@dataclass(frozen=True)
class LiberoScene:
    """Every entity of one BDDL problem, by id, and the way back from BDDL names."""

    entities: Mapping[str, Entity]
    by_bddl: Mapping[str, str]  # BDDL object / region name -> entity id

    def entity_of(self, bddl_name: str) -> str:
        """The entity id of a BDDL object or region name (KeyError when the scene has none)."""
        return self.by_bddl[bddl_name]

    @classmethod
    def of(cls, problem: BddlProblem) -> LiberoScene:
        names = {**problem.objects, **problem.fixtures}
        stems: dict[str, int] = {}
        for name in names:
            stem = _SUFFIX.sub("", name)
            stems[stem] = stems.get(stem, 0) + 1
        entities: dict[str, Entity] = {}
        by_bddl: dict[str, str] = {}
        for name, category in names.items():
            stem = _SUFFIX.sub("", name)
            eid = stem if stems[stem] == 1 else name
            if category in CATEGORY_TYPES or name in problem.objects:
                etype = CATEGORY_TYPES.get(category, EntityType.OBJECT)
                suffix = CONTAINER_REGIONS.get(category)
                region = f"{name}_{suffix}" if suffix else None
                words = CATEGORY_NAMES.get(category, category.replace("_", " "))
                entities[eid] = Entity(eid, etype, name, region, words)
                by_bddl[name] = eid
                if region:
                    by_bddl[region] = eid
        for region in problem.regions:
            m = _DRAWER_REGION.match(region)
            if m is not None:
                eid = f"{m.group('pos')}_drawer"
                entities[eid] = Entity(eid, EntityType.DRAWER, m.group("fixture"), region, eid.replace("_", " "))
                by_bddl[region] = eid
        return cls(MappingProxyType(entities), MappingProxyType(by_bddl))
