"""Subcommands of the ``dt2c`` console script (one module each, ``main(argv) -> int``)."""
