"""Skill ontology, capability profiles, normalization and the executable-space projection compiler."""
