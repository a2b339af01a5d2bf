"""Hybrid navigation replayed: LiDAR row tracking, GNSS tracking, and their fusion by delta."""
