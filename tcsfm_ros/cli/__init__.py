"""The ``tcsfm`` command line: one command with subcommands."""
