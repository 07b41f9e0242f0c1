"""Task state: scene belief, task memory and evidence, the task graph. Pure Python; only the evidence store spills."""
