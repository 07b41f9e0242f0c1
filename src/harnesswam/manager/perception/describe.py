"""A compact text description of a percept, for a text-only VLM (the scene as the embedded perception sees it)."""

from __future__ import annotations

from harnesswam.manager.perception.facts import place_type
from harnesswam.manager.perception.types import FLOOR, GRIPPER, Percept
from harnesswam.skills.ontology import relation_for


def _name(entity_id: str) -> str:
    return entity_id.replace("_", " ")


def _where(location: str, percept: Percept) -> str:
    if location == GRIPPER:
        return "in the gripper"
    if location == FLOOR:
        return "on the floor (fallen off the table)"
    return f"{relation_for(place_type(location, percept)) or 'at'} the {_name(location)}"


def describe_percept(percept: Percept) -> str:
    """Several short lines: what is held, where each seen object is, the containers, the drawers."""
    held = f"the {_name(percept.holding)}" if percept.holding else "nothing"
    lines = [f"Step {percept.step}. The gripper holds {held} (confidence {percept.holding_confidence:.2f})."]
    if percept.objects:
        seen = []
        for o in sorted(percept.objects, key=lambda o: o.id):
            at = (
                f" near ({o.position[0]:.2f}, {o.position[1]:.2f}) m"
                if o.position and o.location not in (GRIPPER,)
                else ""
            )
            seen.append(f"the {_name(o.id)} {_where(o.location, percept)}{at} ({o.confidence:.2f})")
        lines.append("Seen objects: " + "; ".join(seen) + ".")
    else:
        lines.append("No object is seen.")
    if percept.containers:
        boxes = [f"a {c.id} at ({c.position[0]:.2f}, {c.position[1]:.2f}) m" for c in percept.containers]
        lines.append("Containers on the table: " + "; ".join(boxes) + ".")
    states = []
    for d in percept.drawers:
        state = "open" if d.open else "closed" if d.open is False else "part open"
        states.append(f"the {_name(d.id)} is {state} ({round(100 * d.opening)} % of its travel)")
    if states:
        lines.append("Drawers: " + "; ".join(states) + ".")
    if percept.button_visible:
        lines.append("The button is on the table.")
    if percept.labels:
        named = [f"{lab.id} is the {lab.name} ({lab.type}" + (f", {lab.image_x:.2f} across the view)" if lab.image_x
                 is not None else ")") for lab in percept.labels]  # fmt: skip
        lines.append("Entities (id: name, type, place across the agent view from left 0 to right 1): "
                     + "; ".join(named) + ".")  # fmt: skip
    lines.append("Closed drawers and the inside of the bin cannot be seen from the fixed camera.")
    return "\n".join(lines)
