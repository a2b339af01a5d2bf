"""Hough images of LiDAR clouds: the representation the background model learns from."""

from agrilog.hough.transform import HoughParams, hough_image, hough_votes, hough_votes_reference

__all__ = ["HoughParams", "hough_image", "hough_votes", "hough_votes_reference"]
