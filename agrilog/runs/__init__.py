"""Runs: log clouds aligned with RTK poses, cropped to the region of interest, on disk."""
