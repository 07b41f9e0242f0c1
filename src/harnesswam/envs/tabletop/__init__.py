"""The embedded MuJoCo tabletop suite.

Importing this package registers the gymnasium ids ``harnesswam/tabletop-<name>-v<k>`` of every task when
gymnasium is installed (like other gymnasium env packages); without gymnasium the import does nothing else.
"""

from __future__ import annotations


def _register_gym_envs() -> None:
    try:
        import gymnasium  # noqa: F401
    except ModuleNotFoundError as exc:
        if exc.name == "gymnasium":
            return
        raise
    from harnesswam.envs.tabletop.env import register_gym_envs

    register_gym_envs()


_register_gym_envs()
