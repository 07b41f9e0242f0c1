"""Median time of the projection compiler on 10-, 50-, 100- and 1,000-node plans, and the 1000/100 ratio.

Run: ``.venv/bin/python benchmarks/compile_bench.py``. The plans are chains over the example scene that use
every check: drawers opened and closed, objects picked and placed in and on receptacles, button presses,
cognitive observe/verify nodes, and (every 50 nodes) an alias and a missing pick the compiler repairs.
Targets: under 2 ms median for 50 nodes; ratio at most 15 (near-linear growth). The figures are process CPU
time (robust to other load on a shared machine); wall time is printed beside them.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.skills.compiler import compile_plan
from harnesswam.skills.example_data import examples_dir
from harnesswam.skills.scene import SceneState

SCENE = Path(str(examples_dir().joinpath("drawer_to_plate.scene.json")))
CYCLE: list[tuple[str, str, dict[str, str]]] = [
    ("open", "motor", {"target": "middle_drawer"}),
    ("observe", "cognitive", {"target": "middle_drawer"}),
    ("pick", "motor", {"object": "blue_cylinder"}),
    ("place", "motor", {"object": "blue_cylinder", "target": "middle_drawer"}),
    ("close", "motor", {"target": "middle_drawer"}),
    ("press", "motor", {"target": "button"}),
    ("open", "motor", {"target": "middle_drawer"}),
    ("pick", "motor", {"object": "blue_cylinder"}),
    ("place", "motor", {"object": "blue_cylinder", "target": "bowl"}),
    ("close", "motor", {"target": "middle_drawer"}),
]


def make_plan(n: int) -> dict[str, Any]:
    """A chain of n nodes; every 50th node is a raw 'put the cylinder in the bowl' without the pick before it."""
    nodes: list[dict[str, Any]] = []
    for i in range(n):
        op, kind, args = CYCLE[i % len(CYCLE)]
        if i % 50 == 48:  # needs an alias resolved, an operator normalized and a pick inserted
            op, kind, args = "place", "motor", {"object": "the cylinder", "target": "bowl"}
            nodes[-1] = {**nodes[-1], "op": "verify", "kind": "cognitive", "args": {"target": "bowl"}}
        nodes.append(
            {
                "id": f"n{i}",
                "op": "put" if i % 50 == 48 else op,
                "args": dict(args),
                "deps": [f"n{i - 1}"] if i else [],
                "kind": kind,
            }
        )
    return {
        "format": "harnesswam.plan/v1",
        "instruction": f"benchmark plan of {n} nodes",
        "variables": [],
        "nodes": nodes,
    }


def median_ms(n: int, scene: SceneState, profile: CapabilityProfile, repeats: int) -> tuple[float, float, int]:
    """Median CPU time and median wall time of one compile, in ms, and the number of repairs made."""
    plan = json.loads(json.dumps(make_plan(n)))
    result = compile_plan(plan, scene, profile)
    assert result.executable, getattr(result, "violations", None)
    cpu, wall = [], []
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        compile_plan(plan, scene, profile)
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return statistics.median(cpu) * 1e3, statistics.median(wall) * 1e3, len(result.repairs)


def main() -> int:
    """Print the figures; return the exit code: 1 if any target is missed."""
    scene, profile = SceneState.load(SCENE), CapabilityProfile.scripted_tabletop()
    compile_plan(make_plan(10), scene, profile)  # warm-up
    results = {}
    for n, repeats in ((10, 300), (50, 200), (100, 100), (1000, 21)):
        cpu, wall, repairs = median_ms(n, scene, profile, repeats)
        results[n] = cpu
        print(f"{n:>5} nodes: median {cpu:8.3f} ms CPU ({wall:8.3f} ms wall) over {repeats} runs, {repairs} repairs")
    ratio = results[1000] / results[100]
    print(f"ratio 1000/100: {ratio:.2f} ({'meets' if ratio <= 15 else 'MISSES'} the target <= 15)")
    print(f"50-node median {'meets' if results[50] < 2.0 else 'MISSES'} the 2 ms target")
    return 0 if ratio <= 15 and results[50] < 2.0 else 1


if __name__ == "__main__":
    sys.exit(main())
