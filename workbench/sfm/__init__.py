"""Reconstruction from images and RGB-D: TSDF fusion of posed depth frames (``tsdf``)."""
