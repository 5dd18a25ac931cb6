"""Evaluation: AP variants identical to pycocotools and the VOC devkit, 3D metrics, tables."""
