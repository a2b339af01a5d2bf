"""agrilog: review agricultural-robot runs and tell where LiDAR row tracking could be trusted.

The flow is logs -> run (ingest) -> dataset (label) -> model (train) -> report (evaluate);
each stage is a subpackage, and `agrilog.cli` is the thin command-line layer over them.
"""

import logging

__version__ = "0.1.0"

# A library stays silent unless its user routes its loggers somewhere (the CLI's -v and
# --log-file do); without a handler Python's last resort would print every warning and error
# on stderr, a second time beside the CLI's own line.
logging.getLogger(__name__).addHandler(logging.NullHandler())

__all__ = ["__version__"]
