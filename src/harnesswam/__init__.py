"""HarnessWAM: an agentic runtime that makes World Action Models complete long, multi-stage tasks."""

__version__ = "0.1.0"
