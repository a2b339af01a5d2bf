"""`python -m agrilog` runs the command-line interface."""

from agrilog.cli.launch import main

main()
