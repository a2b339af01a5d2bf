"""agrilog: review agricultural-robot runs and tell where LiDAR row tracking could be trusted.

The flow is logs -> run (ingest) -> dataset (label) -> model (train) -> report (evaluate);
each stage is a subpackage, and `agrilog.cli` is the thin command-line layer over them.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
