"""Flat drivers, one per workflow (hloc's pipelines are the model): each chains the stages
for the command line, the notebooks and the benchmarks and returns a typed result.

- ``pipelines.labels``: scene folders -> label datasets (``main``), with skipping and the
  owned-output rules;
- ``pipelines.backprojection``: a scene and 2D detections -> per-view boxes, merged objects
  and their evaluation (``run``, ``compare_methods``, ``write``).
"""
