"""Workbench: 2D-3D object detection on reconstructions."""
