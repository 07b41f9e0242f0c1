"""Evaluation: runners, executors, metrics, plan diagnostics, reports."""
