"""`python -m agrilog` runs the command-line interface."""

from agrilog.cli.main import main

main()
