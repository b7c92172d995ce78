"""Errors that reach the user as one line (exit code 2), never as a traceback unless --debug."""

from __future__ import annotations


class UserError(Exception):
    """A mistake the user can fix (bad argument, missing file, unknown device); one line."""

    exit_code = 2
