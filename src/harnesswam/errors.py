"""Exceptions shared across packages; the CLI turns `UserError` into one line and exit code 2."""


class HarnessError(Exception):
    """Base class of every error HarnessWAM raises on purpose."""


class UserError(HarnessError):
    """Bad input from a user (a file, a flag, a config value); the message names what is wrong."""


class MissingDependencyError(UserError):
    """An optional extra is not installed; the message carries the exact install line."""
