"""Simulated vineyard runs written as real log files, with their field and ground truth."""
