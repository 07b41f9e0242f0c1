"""The `harnesswam` command line: one typer app; each command lives in `harnesswam.commands.<area>`.

Every command resolves its options, builds objects and calls a library function. Every user mistake, whether
typer rejects an option value or a command raises `UserError`, prints one line `harnesswam: error: ...` on stderr
and exits with code 2, never a traceback. Ctrl-C exits 130 and SIGTERM 143 (128 + the signal), both after the
command has removed its temporary files.
"""

from __future__ import annotations

import signal
import sys
import threading
from typing import Annotated

import typer

from harnesswam.errors import UserError

EXIT_INVALID_INPUT = 2
EXIT_INTERRUPTED = 128 + signal.SIGINT
EXIT_TERMINATED = 128 + signal.SIGTERM
_HELP = "HarnessWAM: make World Action Models complete long, partially observable, multi-stage tasks."


def build_app() -> typer.Typer:
    """The app with every area's commands registered."""
    import harnesswam.commands.wam_train as wam_train
    from harnesswam.commands import diagnose_plans, evaluate, plans, progress, run, serve, serve_wam, sim, vlm

    app = typer.Typer(name="harnesswam", help=_HELP, invoke_without_command=True, add_completion=False)
    app.callback()(_root)
    app.command("version", help="Print the HarnessWAM version.")(_print_version)
    for area in (plans, sim, progress, vlm, run, evaluate, diagnose_plans, serve_wam, serve, wam_train):
        area.register(app)
    return app


def _print_version() -> None:
    from harnesswam import __version__

    print(__version__)


def _version_flag(value: bool) -> None:
    if value:
        _print_version()
        raise typer.Exit(0)


def _root(
    ctx: typer.Context,
    version: Annotated[
        bool,
        typer.Option("--version", help="Print the HarnessWAM version and exit.", is_eager=True, callback=_version_flag),
    ] = False,
) -> None:
    """HarnessWAM's commands; alone, the help."""
    if ctx.invoked_subcommand is None:
        print(ctx.get_help())
        raise typer.Exit(0)


def _usage_line(exc: typer.TyperException, command: str | None) -> str:
    """One line for an error typer found in the arguments, pointing at the command's --help (``command``: the
    command named in the arguments, for errors that carry no context)."""
    format_message = getattr(exc, "format_message", None)
    message = " ".join((format_message() if callable(format_message) else str(exc)).split())
    message = message.replace("Value error, ", "")  # typer validates through pydantic; its prefix says nothing
    ctx = getattr(exc, "ctx", None)
    path = ctx.command_path if ctx is not None else " ".join(filter(None, ("harnesswam", command)))
    hint = f" (see '{path} --help')"
    return f"harnesswam: error: {message}{hint}"


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    app = build_app()
    received: list[int] = []

    def terminate(signum: int, frame: object) -> None:
        """SIGTERM unwinds like Ctrl-C, so commands remove their temporary files on the way out."""
        received.append(signum)
        raise KeyboardInterrupt

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, terminate) if main_thread else None
    try:
        code = app(args=argv, prog_name="harnesswam", standalone_mode=False)
        sys.stdout.flush()  # surface a full or closed stdout here, as an error line, not at interpreter exit
    except UserError as exc:
        print(f"harnesswam: error: {exc}", file=sys.stderr)
        return EXIT_INVALID_INPUT
    except OSError as exc:  # an unwritable path or a full disk: the system's reason and the file, one line
        where = f": {exc.filename}" if exc.filename else ""
        print(f"harnesswam: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return EXIT_INVALID_INPUT
    except typer.TyperException as exc:  # bad option values, missing options, unknown commands
        args = sys.argv[1:] if argv is None else argv
        names = {c.name for c in app.registered_commands}
        print(_usage_line(exc, next((a for a in args if a in names), None)), file=sys.stderr)
        return EXIT_INVALID_INPUT
    except (typer.Abort, KeyboardInterrupt):
        return EXIT_TERMINATED if received else EXIT_INTERRUPTED
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    if code == EXIT_INTERRUPTED and received:  # typer turns the interrupt into exit code 130
        return EXIT_TERMINATED
    return code if isinstance(code, int) else 0


if __name__ == "__main__":
    sys.exit(main())
