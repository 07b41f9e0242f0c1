"""The runtime loop (Algorithm 1), recovery, budgets, baselines, configs."""
