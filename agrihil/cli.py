"""The one `agrihil` command: subcommands per job (see `agrihil --help`).

Problems the user can fix (a bad config, a missing file) print one line per problem and exit
with code 2; `--debug` shows the traceback instead.
"""

from __future__ import annotations

import logging
import sys

import typer

from agrihil import __version__
from agrihil.commands import batch_cmd
from agrihil.commands import calibrate_cmd
from agrihil.commands import camera_cmd
from agrihil.commands import can_cmd
from agrihil.commands import config_cmd
from agrihil.commands import decode
from agrihil.commands import devices
from agrihil.commands import doctor
from agrihil.commands import drive
from agrihil.commands import emulate
from agrihil.commands import emulate_motor
from agrihil.commands import install
from agrihil.commands import eval_cmd
from agrihil.commands import logs
from agrihil.commands import monitor_cmd
from agrihil.commands import ntrip_cmd
from agrihil.commands import record
from agrihil.commands import replay
from agrihil.commands import run_cmd
from agrihil.commands import rows_cmd
from agrihil.commands import sim_cmd
from agrihil.commands import train_cmd
from agrihil.config import ConfigError, redact_secrets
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
app.command("run")(run_cmd.run)
app.command("sim")(sim_cmd.sim)
app.command("record")(record.record)
app.command("replay")(replay.replay)
app.command("info")(logs.info)
app.command("view")(logs.view)
app.command("export")(logs.export)
app.command("monitor")(monitor_cmd.monitor)
app.add_typer(eval_cmd.app, name="eval")
app.add_typer(train_cmd.app, name="train")
app.add_typer(rows_cmd.app, name="rows")
app.add_typer(config_cmd.app, name="config")
app.add_typer(decode.app, name="decode")
app.add_typer(emulate.app, name="emulate")
emulate.app.command("motor")(emulate_motor.motor)
app.add_typer(camera_cmd.app, name="camera")
app.add_typer(can_cmd.app, name="can")
app.add_typer(batch_cmd.app, name="batch")
app.add_typer(calibrate_cmd.app, name="calibrate")
app.command("devices")(devices.devices)
app.command("doctor")(doctor.doctor)
app.add_typer(ntrip_cmd.app, name="ntrip")
app.add_typer(install.app, name="install")
app.command("drive")(drive.drive)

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
    for handler in logging.getLogger().handlers:
        handler.setFormatter(_RedactingFormatter(handler.formatter))


class _RedactingFormatter(logging.Formatter):
    """Log lines with URL passwords masked, whichever module wrote them."""

    def __init__(self, inner: logging.Formatter | None) -> None:
        super().__init__()
        self.inner = inner or logging.Formatter()

    def format(self, record: logging.LogRecord) -> str:
        return redact_secrets(self.inner.format(record))


def main() -> None:
    """Entry point: run the typer app, turning user errors into one line and exit code 2."""
    try:
        rc = app(standalone_mode=False, prog_name="agrihil")
        if isinstance(rc, int) and rc:  # typer.Exit(code) inside a command lands here
            sys.exit(rc)
    except (ConfigError, UserError) as exc:
        if _state["debug"]:
            raise
        print(f"error: {redact_secrets(str(exc))}", file=sys.stderr)
        sys.exit(2)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.Abort:
        print("aborted", file=sys.stderr)
        sys.exit(130)
    except typer.TyperException as exc:
        _usage_error(exc)


def _usage_error(exc: typer.TyperException) -> None:
    """A usage mistake (missing or bad argument, unknown command or option): one line naming
    it, one line pointing to --help, exit 2. typer >= 0.29 bundles its own click, so these are
    ``typer.TyperException``, not ``click.ClickException``."""
    ctx = getattr(exc, "ctx", None)
    path = ctx.command_path if ctx is not None else "agrihil"
    if type(exc).__name__ == "NoArgsIsHelpError" and ctx is not None:
        subs = getattr(ctx.command, "commands", {})
        message = f"{path} needs a subcommand" + (f": {', '.join(subs)}" if subs else "")
    else:
        message = f"{path}: {exc.format_message()}"
    print(f"error: {' '.join(message.split())}", file=sys.stderr)
    print(f"usage: {ctx.get_usage().removeprefix('Usage: ')} (try '{path} --help')"
          if ctx is not None else "try 'agrihil --help'", file=sys.stderr)
    sys.exit(2)


if __name__ == "__main__":
    main()
