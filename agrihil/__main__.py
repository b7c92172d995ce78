"""`python -m agrihil` is the `agrihil` command."""

from agrihil.cli import main

main()
