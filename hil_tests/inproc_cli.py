"""An `agrihil` command run inside the test process, through the same ``cli.main`` the console
script calls (its one-line errors and exit codes included), with the result shaped like
``subprocess.run``'s. A fresh ``python -m agrihil`` costs seconds of imports (numpy, pydantic,
the stack); tests that check what a command does, not the process boundary, use this. The
entry point itself stays covered by the subprocess tests that remain (``test_cli_usage``,
the live pty recording)."""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys


def agrihil(*args: str) -> subprocess.CompletedProcess:
    """``agrihil ARGS`` in-process: its exit code and what it printed on stdout and stderr."""
    from agrihil import cli

    out, err = io.StringIO(), io.StringIO()
    argv = sys.argv
    sys.argv = ["agrihil", *args]
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            cli.main()
        code = 0
    except SystemExit as exc:
        if isinstance(exc.code, str):  # sys.exit("message"): Python prints it, exit code 1
            err.write(exc.code + "\n")
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        sys.argv = argv
    return subprocess.CompletedProcess(["agrihil", *args], code, out.getvalue(), err.getvalue())
