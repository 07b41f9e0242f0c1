"""The `harnesswam` command line: one typer app; each command lives in `harnesswam.commands.<area>`.

Every command resolves its options, builds objects and calls a library function. User mistakes
(`UserError`) print one line naming what is wrong and exit with code 2, never a traceback.
"""

from __future__ import annotations

import signal
import sys
import threading

import typer

from harnesswam.errors import UserError

EXIT_INVALID_INPUT = 2
_HELP = "HarnessWAM: make World Action Models complete long, partially observable, multi-stage tasks."


def build_app() -> typer.Typer:
    """The app with every area's commands registered."""
    from harnesswam.commands import plans, progress, sim

    app = typer.Typer(name="harnesswam", help=_HELP, no_args_is_help=True, add_completion=False)
    app.callback()(lambda: None)
    app.command("version", help="Print the HarnessWAM version.")(_version)
    for area in (plans, sim, progress):
        area.register(app)
    return app


def _version() -> None:
    from harnesswam import __version__

    print(__version__)


def _terminate(signum: int, frame: object) -> None:
    """SIGTERM unwinds like Ctrl-C, so commands remove their temporary files on the way out."""
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    app = build_app()
    previous = (
        signal.signal(signal.SIGTERM, _terminate) if threading.current_thread() is threading.main_thread() else None
    )
    try:
        app(args=argv, standalone_mode=True)
        sys.stdout.flush()  # surface a full or closed stdout here, as an error line, not at interpreter exit
    except UserError as exc:
        print(f"harnesswam: error: {exc}", file=sys.stderr)
        return EXIT_INVALID_INPUT
    except OSError as exc:  # an unwritable path or a full disk: the system's reason and the file, one line
        where = f": {exc.filename}" if exc.filename else ""
        print(f"harnesswam: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return EXIT_INVALID_INPUT
    except SystemExit as exc:  # typer exits with the command's code; usage errors exit 2 with a message
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else EXIT_INVALID_INPUT)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 0


if __name__ == "__main__":
    sys.exit(main())
