"""Exceptions shared across packages; the CLI turns `UserError` into one line and exit code 2."""

import os


class HarnessError(Exception):
    """Base class of every error HarnessWAM raises on purpose."""


class UserError(HarnessError):
    """Bad input from a user (a file, a flag, a config value); the message names what is wrong."""


class MissingDependencyError(UserError):
    """An optional extra is not installed; the message carries the exact install line."""


class OutputExistsError(UserError):
    """A command would replace an existing output; it does so only when asked (`--force`)."""

    def __init__(self, path: object) -> None:
        what = "already exists and is not empty" if os.path.isdir(str(path)) else "already exists"
        super().__init__(f"{path} {what}; pass --force to replace it")
        self.path = path


class WAMError(HarnessError):
    """A remote WAM could not give a usable action chunk; the episode ends with exit status error."""


class WAMConnectionError(WAMError):
    """The WAM server could not be reached, stopped answering within the timeout, or went away for good."""


class WAMProtocolError(WAMError):
    """The WAM server sent something that is not a valid reply (bad encoding, an error frame, a bad action)."""
