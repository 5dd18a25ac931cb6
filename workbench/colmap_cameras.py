"""COLMAP's camera models as the workbench's (OpenCV's 5-coefficient model), both ways.

COLMAP puts pixel (0, 0) at the top-left pixel's corner, the workbench (as OpenCV) at its
centre: principal points are shifted by 0.5 px crossing over. The models that map onto
OpenCV's exactly: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, and FULL_OPENCV
with k4 = k5 = k6 = 0 (its rational terms off). Shared by the COLMAP text reader
(``dataio.colmap``) and the pycolmap bridge (``sfm.colmap``).
"""

from __future__ import annotations

import numpy as np

from workbench.structs import Distortion, Intrinsics

PIXEL_CENTRE = 0.5  # workbench pixel + 0.5 = COLMAP pixel
# model name -> number of parameters
CAMERA_MODELS = {
    "SIMPLE_PINHOLE": 3, "PINHOLE": 4, "SIMPLE_RADIAL": 4, "RADIAL": 5, "OPENCV": 8,
    "FULL_OPENCV": 12,
}  # fmt: skip


def camera_from_params(
    model: str, width: int, height: int, params
) -> tuple[Intrinsics, Distortion]:
    """The workbench's intrinsics and distortion of a COLMAP camera (model, size, params).
    Raises ValueError for another model, a wrong parameter count, or FULL_OPENCV with its
    rational terms set."""
    p = np.asarray(params, np.float64).ravel()
    if model not in CAMERA_MODELS:
        raise ValueError(
            f"camera model {model} is not supported (supported: {', '.join(CAMERA_MODELS)})"
        )
    if len(p) != CAMERA_MODELS[model]:
        raise ValueError(f"{model} takes {CAMERA_MODELS[model]} parameters, got {len(p)}")
    if model == "SIMPLE_PINHOLE":
        (f, cx, cy), dist = p, Distortion()
        fx = fy = f
    elif model == "PINHOLE":
        (fx, fy, cx, cy), dist = p, Distortion()
    elif model == "SIMPLE_RADIAL":
        f, cx, cy, k = p
        fx = fy = f
        dist = Distortion(k1=k)
    elif model == "RADIAL":
        f, cx, cy, k1, k2 = p
        fx = fy = f
        dist = Distortion(k1=k1, k2=k2)
    elif model == "OPENCV":
        fx, fy, cx, cy, k1, k2, p1, p2 = p
        dist = Distortion(k1, k2, p1, p2)
    else:
        if np.any(p[9:]):
            raise ValueError("FULL_OPENCV with k4, k5 or k6 set has no 5-coefficient form")
        fx, fy, cx, cy, k1, k2, p1, p2, k3 = p[:9]
        dist = Distortion(k1, k2, p1, p2, k3)
    return Intrinsics(fx, fy, cx - PIXEL_CENTRE, cy - PIXEL_CENTRE, width, height), dist


def params_from_camera(intrinsics: Intrinsics, distortion: Distortion) -> tuple[str, list[float]]:
    """(model, params) of COLMAP for a workbench camera: PINHOLE without distortion, OPENCV
    when k3 = 0, otherwise FULL_OPENCV with k4 = k5 = k6 = 0 (the same model)."""
    K, d = intrinsics, distortion
    centre = [K.fx, K.fy, K.cx + PIXEL_CENTRE, K.cy + PIXEL_CENTRE]
    if d.is_zero:
        return "PINHOLE", centre
    params = centre + [d.k1, d.k2, d.p1, d.p2]
    if d.k3 != 0:
        return "FULL_OPENCV", params + [d.k3, 0.0, 0.0, 0.0]
    return "OPENCV", params
