"""Subcommands of ``slung`` (see :mod:`app.cli`)."""
