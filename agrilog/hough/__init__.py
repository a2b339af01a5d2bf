"""Hough images of LiDAR clouds: the representation the background model learns from."""
