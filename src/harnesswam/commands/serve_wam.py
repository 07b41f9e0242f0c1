"""`harnesswam serve-wam`: one of our WAMs behind the openpi websocket protocol (`harnesswam.wam.server`), or
vla-eval's (`--protocol vla-eval`: `harnesswam.integrations.vla_eval_server`).

``--wam scripted`` serves the scripted executor: the ORACLE executor served remotely, for testing the wire path,
not a learned policy. It reads privileged simulator state, so the server keeps a mirror of the client's world: a
`TabletopSim` of the same task and seed (rendering nothing) that each request's ``"harnesswam/sim_state"``
(`TabletopSim.world_state()`, sent by `WebsocketWAM(..., sim_state=episode.privileged.world_state)`) overwrites
before the executor reads it. One server serves one episode (task, seed); the mirror cannot tell a client that
runs another seed of the task.
"""

from __future__ import annotations

from typing import Annotated, Any

import typer

from harnesswam.errors import UserError

PROTOCOLS = ("openpi", "vla-eval")


def register(app: typer.Typer) -> None:
    """Add this area's commands to `app`."""
    app.command(
        "serve-wam",
        help="Serve a WAM of ours over a websocket protocol (openpi, vla-eval) until Ctrl-C; GET /healthz (openpi) or "
        "/health (vla-eval) answers 200.",
    )(serve_wam_command)


def serve_wam_command(
    task: Annotated[str, typer.Option("--task", help="Task id of the episode the served scripted WAM mirrors.")],
    seed: Annotated[int, typer.Option("--seed", help="Episode seed (the mirror's scene and the executor's failures).")],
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
    """A `WAMServer` (not started) of the scripted executor over a mirror episode of `task` reset with `seed`."""
    from harnesswam.envs.tabletop.core import JOINT_HI, JOINT_LO, TabletopSim
    from harnesswam.envs.tabletop.env import TabletopPrivileged
    from harnesswam.envs.tabletop.executor import FailureConfig, ScriptedExecutor
    from harnesswam.wam.server import WAMServer
    from harnesswam.wam.websocket import SIM_STATE_KEY

    try:
        config = FailureConfig.scaled(failure_scale) if failures else FailureConfig.off()
    except ValueError as exc:
        raise UserError(str(exc)) from None
    sim = TabletopSim(task, render=False)  # the mirror: nothing steps it, each request overwrites its world
    sim.reset(seed)

    def sync(request: dict[str, Any]) -> None:
        state = request.get(SIM_STATE_KEY)
        if not isinstance(state, dict):
            raise UserError(
                f"the served scripted executor needs the client's simulator state under {SIM_STATE_KEY!r} in every "
                "request: WebsocketWAM(..., sim_state=episode.privileged.world_state)"
            )
        sim.set_world_state(state)

    executor = ScriptedExecutor(TabletopPrivileged(sim), failures=config, seed=seed)
    limits = {"action_low": [*JOINT_LO, 0.0], "action_high": [*JOINT_HI, 1.0], "task": task, "seed": seed}
    return WAMServer(executor, host=host, port=port, metadata=limits, before_infer=sync)
