"""Task state: scene belief, task memory and evidence, the task graph. Pure Python, no I/O."""
