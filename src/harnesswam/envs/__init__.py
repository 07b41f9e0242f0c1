"""Environments: the Env protocol, the embedded MuJoCo tabletop suite, adapters."""
