"""The ``groundstation`` command: argument parsing and printing, one module per sub-command."""
