"""`harnesswam serve-wam`: one of our WAMs behind the openpi websocket protocol (`harnesswam.wam.server`), or
vla-eval's (`--protocol vla-eval`: `harnesswam.integrations.vla_eval_server`).

``--wam scripted`` serves the scripted executor: the ORACLE executor served remotely, for testing the wire path,
not a learned policy. It reads privileged simulator state, so the server keeps a mirror of the client's world: a
`TabletopSim` of the same task and seed (rendering nothing) that each request's ``"harnesswam/sim_state"``
(`TabletopSim.world_state()`, sent by `WebsocketWAM(..., sim_state=episode.privileged.world_state)`) overwrites
before the executor reads it.

One server serves many episodes: a client that announces its episode (``"harnesswam/episode"``: task, seed, a
client id, ``start`` on its first request, the prompts reset since its last infer) gets a mirror and an executor
of its own, built fresh for that (task, seed) at its start, so `harnesswam eval --wam ws://...` runs any number of
episodes, at once or in turn, against one server with the in-process results. The executor is reset once per
reset the client made (the extra resets replayed before the server's own), as in process. Requests without the
announcement share the episode of ``--task`` / ``--seed``. At most `MAX_EPISODES` announced episodes are kept
(the least recently used is dropped); a request of a dropped one is an error, never a silently fresh executor.
"""

from __future__ import annotations

from typing import Annotated, Any

import typer

from harnesswam.errors import UserError

PROTOCOLS = ("openpi", "vla-eval")
MAX_EPISODES = 32  # announced episodes a server keeps a mirror of (more than any evaluation runs at once)


def register(app: typer.Typer) -> None:
    """Add this area's commands to `app`."""
    app.command(
        "serve-wam",
        help="Serve a WAM of ours over a websocket protocol (openpi, vla-eval) until Ctrl-C; GET /healthz (openpi) or "
        "/health (vla-eval) answers 200.",
    )(serve_wam_command)


def serve_wam_command(
    task: Annotated[str, typer.Option("--task", help="Task id of the mirrored episode when a client announces none.")],
    seed: Annotated[
        int, typer.Option("--seed", help="Seed of that episode (the mirror's scene and the executor's failures).")
    ],
    wam: Annotated[str, typer.Option("--wam", help="The WAM to serve: scripted (the oracle executor).")] = "scripted",
    port: Annotated[int, typer.Option("--port", help="TCP port (0: any free port, printed).")] = 8000,
    host: Annotated[str, typer.Option("--host", help="Address to listen on.")] = "127.0.0.1",
    protocol: Annotated[str, typer.Option("--protocol", help="Wire protocol: openpi or vla-eval.")] = "openpi",
    failures: Annotated[
        str, typer.Option("--failures", help="The executor's failures: default, off, or SCALE times the default rates.")
    ] = "default",
) -> None:
    """Check the options, build the served WAM and serve it until interrupted."""
    from harnesswam.commands.run import failure_option
    from harnesswam.commands.sim import _check_seed

    if protocol not in PROTOCOLS:
        raise UserError(f"--protocol must be one of {PROTOCOLS}, got {protocol!r}")
    if wam != "scripted":
        raise UserError(f"--wam must be 'scripted' (the only WAM this command serves), got {wam!r}")
    if not 0 <= port <= 65535:
        raise UserError(f"--port must be in 0..65535, got {port}")
    _check_seed(seed)
    enabled, scale = failure_option(failures)
    if protocol == "vla-eval":
        from harnesswam.integrations.vla_eval_server import scripted_model_server, serve_forever

        label = f"the scripted executor (oracle) of {task} seed {seed} over vla-eval"
        serve_forever(scripted_model_server(task, seed, enabled, scale), host, port, label)
        return
    server = scripted_server(task, seed, enabled, scale, host=host, port=port)
    print(f"serving the scripted executor (oracle) of {task} seed {seed} at {server.url}", flush=True)
    try:
        server.serve_forever()
    finally:
        server.close()


def scripted_server(
    task: str, seed: int, failures: bool = True, failure_scale: float = 1.0, host: str = "127.0.0.1", port: int = 0
) -> Any:
    """A `WAMServer` (not started) of the scripted executor over mirror episodes, `task` reset with `seed` when a
    client announces none (module docstring)."""
    from harnesswam.envs.tabletop.core import JOINT_HI, JOINT_LO
    from harnesswam.envs.tabletop.executor import FailureConfig
    from harnesswam.wam.server import WAMServer

    try:
        config = FailureConfig.scaled(failure_scale) if failures else FailureConfig.off()
    except ValueError as exc:
        raise UserError(str(exc)) from None
    served = MirroredExecutor(task, seed, config)
    limits = {"action_low": [*JOINT_LO, 0.0], "action_high": [*JOINT_HI, 1.0], "task": task, "seed": seed}
    return WAMServer(served, host=host, port=port, metadata=limits, before_infer=served.sync)


class MirroredExecutor:
    """The served WAM: the scripted executor of the request's episode over its mirror world (module docstring).
    `sync(request)` selects the episode and sets its mirror; `reset` and `infer` go to that episode's executor
    (the server calls all three under one lock, in that order)."""

    def __init__(self, task: str, seed: int, failures: Any) -> None:
        from collections import OrderedDict

        self._failures = failures
        self._default = self._build(task, seed)
        self._episodes: OrderedDict[str, tuple[Any, Any]] = OrderedDict()  # id -> (mirror sim, executor), LRU
        self._current = self._default

    @property
    def metadata(self) -> dict[str, Any]:
        return self._default[1].metadata

    def reset(self, prompt: str) -> None:
        self._current[1].reset(prompt)

    def infer(self, obs: Any) -> Any:
        return self._current[1].infer(obs)

    def sync(self, request: dict[str, Any]) -> None:
        """Select the request's episode, overwrite its mirror with the client's world, replay its extra resets."""
        from harnesswam.wam.websocket import EPISODE_KEY, SIM_STATE_KEY

        state = request.get(SIM_STATE_KEY)
        if not isinstance(state, dict):
            raise UserError(
                f"the served scripted executor needs the client's simulator state under {SIM_STATE_KEY!r} in every "
                "request: WebsocketWAM(..., sim_state=episode.privileged.world_state)"
            )
        episode = request.get(EPISODE_KEY)
        resets: list[str] = []
        if episode is None:
            self._current = self._default
        else:
            self._current, resets = self._select(episode)
        self._current[0].set_world_state(state)
        for prompt in resets[:-1]:  # the last reset is the server's own (the request carries the reset flag)
            self._current[1].reset(prompt)

    def _select(self, episode: Any) -> tuple[tuple[Any, Any], list[str]]:
        from harnesswam.wam.websocket import EPISODE_KEY

        fields = {"task": str, "seed": int, "id": str, "start": bool, "resets": list}
        if not isinstance(episode, dict) or any(not isinstance(episode.get(k), t) for k, t in fields.items()):
            raise UserError(f"{EPISODE_KEY!r} must be a map of {', '.join(fields)}, got {episode!r:.200}")
        resets = episode["resets"]
        if not all(isinstance(p, str) for p in resets):
            raise UserError(f"{EPISODE_KEY!r}: resets must be prompt strings, got {resets!r:.200}")
        key = episode["id"]
        if episode["start"]:
            from harnesswam.commands.sim import _check_seed
            from harnesswam.envs.tabletop.tasks import get_task

            _check_seed(episode["seed"])
            self._episodes[key] = self._build(get_task(episode["task"]).id, episode["seed"])
            while len(self._episodes) > MAX_EPISODES:
                self._episodes.popitem(last=False)
        elif key not in self._episodes:
            raise UserError(
                f"{EPISODE_KEY!r}: episode {key} is not (or no longer) mirrored here: it did not start on this server, "
                f"or more than {MAX_EPISODES} episodes ran since its last request"
            )
        self._episodes.move_to_end(key)
        return self._episodes[key], resets

    def _build(self, task: str, seed: int) -> tuple[Any, Any]:
        """A mirror of `task` reset with `seed` (it renders nothing; each request overwrites its world) and a
        fresh executor over it seeded with `seed`."""
        from harnesswam.envs.tabletop.core import TabletopSim
        from harnesswam.envs.tabletop.env import TabletopPrivileged
        from harnesswam.envs.tabletop.executor import ScriptedExecutor

        sim = TabletopSim(task, render=False)
        sim.reset(seed)
        return sim, ScriptedExecutor(TabletopPrivileged(sim), failures=self._failures, seed=seed)
