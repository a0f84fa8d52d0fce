"""Subcommands of the ``dopcbf`` CLI (see :mod:`dopcbf_gym.cli`)."""
