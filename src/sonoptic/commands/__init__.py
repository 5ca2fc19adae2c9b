"""Subcommands of the ``sonoptic`` CLI, one module each (see :mod:`sonoptic.cli`)."""
