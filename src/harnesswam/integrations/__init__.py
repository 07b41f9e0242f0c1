"""Adapters that plug HarnessWAM into other projects' frameworks (each needs that project installed)."""
