"""The `agrihil` subcommands, one module per job; `agrihil.cli` registers them.

Modules here import heavy libraries (open3d, torch, depthai) inside the command functions,
so that `agrihil --help` stays fast.
"""
