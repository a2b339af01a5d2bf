"""The console script's entry: `agrilog --version` is answered before anything loads.

Typer, rich and the command modules are most of the start-up; everything but a bare
`--version` goes on to the Typer app.
"""

from __future__ import annotations

import sys


def main() -> None:
    """Console-script entry point."""
    if sys.argv[1:] == ["--version"]:
        from agrilog import __version__

        print(f"agrilog {__version__}")
        return
    from agrilog.cli.main import main as run_app

    run_app()
