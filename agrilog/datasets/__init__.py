"""Hough-image datasets on disk (parquet or npz), written by `agrilog label`."""
