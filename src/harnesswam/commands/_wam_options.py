"""The WAM options `run` and `eval` share: `--wam scripted|ws://HOST:PORT`, `--wam-protocol`, `--wam-keys`,
`--wam-timeout` (docs/wam.md, "A remote WAM in run and eval"); `--wam-protocol vla-eval` speaks vla-eval's
model-server protocol (`wam.vla_eval.VlaEvalWAM`).

Use the `Annotated` aliases as parameter types and resolve them with `wam_option`, before any work:

    def command(wam: WAMOption = "scripted", protocol: WAMProtocol = "openpi", keys: WAMKeys = None, ...):
        remote = wam_option(wam, protocol, keys, timeout, failures)   # None: the in-process scripted executor
"""

from __future__ import annotations

from typing import Annotated, Any

import typer

from harnesswam.errors import UserError

SCRIPTED = "scripted"
DEFAULT_PROTOCOL = "openpi"
DEFAULT_WAM_TIMEOUT_S = 30.0  # wam.websocket.DEFAULT_TIMEOUT (not imported here: it loads numpy)

WAMOption = Annotated[
    str,
    typer.Option(
        "--wam", help="The WAM: scripted (the in-process scripted executor) or ws://HOST:PORT (a WAM server)."
    ),
]
WAMProtocol = Annotated[
    str,
    typer.Option(
        "--wam-protocol",
        help="The server's protocol with --wam ws://...: openpi, lingbot-va or vla-eval (any vla-eval model server).",
    ),
]
WAMKeys = Annotated[
    str | None,
    typer.Option(
        "--wam-keys",
        help="The server's observation and action keys: openpi-libero, lingbot-libero or harnesswam (harnesswam "
        "serve-wam) for openpi and lingbot-va; vla-eval or harnesswam (harnesswam serve-wam --protocol vla-eval) for "
        "vla-eval; default: openpi-libero for openpi, lingbot-libero for lingbot-va, vla-eval for vla-eval.",
    ),
]
WAMTimeout = Annotated[
    float, typer.Option("--wam-timeout", help="Seconds a WAM server's reply may take (--wam ws://...).")
]


def wam_option(
    wam: str, protocol: str = DEFAULT_PROTOCOL, keys: str | None = None, timeout: float = DEFAULT_WAM_TIMEOUT_S,
    failures: str = "default", check: bool = True,
) -> Any:  # fmt: skip
    """The `wam.websocket.RemoteWAM` of the options, or None for the scripted executor; every bad value is one
    `UserError` line. With `check`, the server must answer (after a short bounded retry)."""
    if wam == SCRIPTED:
        remote_only = (("--wam-protocol", protocol, DEFAULT_PROTOCOL), ("--wam-keys", keys, None),
                       ("--wam-timeout", timeout, DEFAULT_WAM_TIMEOUT_S))  # fmt: skip
        given = [name for name, value, default in remote_only if value != default]
        if given:
            raise UserError(f"{', '.join(given)} {'is' if len(given) == 1 else 'are'} for --wam ws://HOST:PORT")
        return None
    if not wam.startswith(("ws://", "wss://")):
        raise UserError(f"--wam must be scripted or a ws://HOST:PORT (or wss://) server url, got {wam!r}")
    if failures != "default":
        raise UserError(
            "--failures sets the in-process scripted executor's failures; a served executor takes them from "
            "`harnesswam serve-wam --failures`"
        )
    from harnesswam.wam.websocket import RemoteWAM

    try:
        remote = RemoteWAM(wam, protocol, keys, timeout)
    except UserError as exc:
        raise UserError(f"--wam: {exc}") from None
    if check:
        check_reachable(remote)
    return remote


def check_reachable(remote: Any) -> None:
    """Open one connection to the server of `remote` (a `RemoteWAM`), read its metadata and close it; a server
    that is not up (after the client's bounded retry) or sends no metadata map is one UserError line."""
    from harnesswam.errors import WAMError

    try:
        remote.client().close()  # the client's bounded retry: 5 attempts, 3 s of backoff
    except WAMError as exc:
        raise UserError(f"--wam {remote.url}: {exc}") from None
