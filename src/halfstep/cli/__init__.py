"""The ``halfstep`` command: one module per subcommand."""
