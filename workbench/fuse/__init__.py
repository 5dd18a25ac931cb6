"""Fusing per-view 3D boxes into objects."""
