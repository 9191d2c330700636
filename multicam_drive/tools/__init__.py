"""The `multicam-drive` command line: one module per subcommand (cli.py dispatches)."""
