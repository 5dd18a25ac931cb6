"""Lifting 2D detections into 3D (mesh back-projection of the coral paper)."""
