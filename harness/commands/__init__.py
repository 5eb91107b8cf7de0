"""The CLI subcommands, one module each (registered by :mod:`harness.cli`)."""
