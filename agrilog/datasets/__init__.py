"""Hough-image datasets on disk (parquet or npz), written by `agrilog label`."""

from agrilog.datasets.dataset import Dataset, load_dataset

__all__ = ["Dataset", "load_dataset"]
