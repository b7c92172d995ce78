"""The one `agrihil` command: subcommands per job (see `agrihil --help`).

Problems the user can fix (a bad config, a missing file) print one line per problem and exit
with code 2; `--debug` shows the traceback instead.
"""

from __future__ import annotations

import logging
import sys

import typer

from agrihil import __version__
from agrihil.commands import camera_cmd
from agrihil.commands import can_cmd
from agrihil.commands import config_cmd
from agrihil.commands import decode
from agrihil.commands import emulate
from agrihil.commands import emulate_motor
from agrihil.commands import eval_cmd
from agrihil.commands import logs
from agrihil.commands import record
from agrihil.commands import replay
from agrihil.commands import sim_cmd
from agrihil.config import ConfigError
from agrihil.errors import UserError

app = typer.Typer(
    name="agrihil",
    help="Hardware-in-the-loop driver and logging stack for agricultural vehicles: drivers, "
         "emulators, recording, replay and a simulated field.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
# the main jobs first, then the tools
app.command("demo")(sim_cmd.demo)
app.command("sim")(sim_cmd.sim)
app.command("record")(record.record)
app.command("replay")(replay.replay)
app.command("info")(logs.info)
app.command("view")(logs.view)
app.command("export")(logs.export)
app.add_typer(eval_cmd.app, name="eval")
app.add_typer(config_cmd.app, name="config")
app.add_typer(decode.app, name="decode")
app.add_typer(emulate.app, name="emulate")
emulate.app.command("motor")(emulate_motor.motor)
app.add_typer(camera_cmd.app, name="camera")
app.add_typer(can_cmd.app, name="can")

_state = {"debug": False}


def _version(value: bool) -> None:
    if value:
        typer.echo(f"agrihil {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks and debug logging."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    _state["debug"] = debug
    logging.basicConfig(level=logging.DEBUG if debug else logging.INFO,
                        format="%(levelname)s %(message)s")


def main() -> None:
    """Entry point: run the typer app, turning user errors into one line and exit code 2."""
    try:
        app(standalone_mode=False)
    except (ConfigError, UserError) as exc:
        if _state["debug"]:
            raise
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.Abort:
        print("aborted", file=sys.stderr)
        sys.exit(130)
    except Exception as exc:  # click usage errors carry their own exit code
        import click

        if isinstance(exc, click.ClickException):
            exc.show()
            sys.exit(exc.exit_code)
        raise


if __name__ == "__main__":
    main()
