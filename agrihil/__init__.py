"""agrihil: hardware-in-the-loop driver and logging stack for agricultural vehicles."""

__version__ = "0.1.0"
