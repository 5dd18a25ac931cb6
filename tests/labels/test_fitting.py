"""Box fitting: the minimum-area rectangle against OpenCV, clean boxes recovered, robustness to
uneven density, outliers and tilt, the canonical front and symmetries.

Cost: under 1 s on one test worker."""

import math

import cv2
import numpy as np
import pytest

from data_recipes.common import box as box_mesh
from workbench.boxes import Box3D, iou_3d
from workbench.labels.canonical import ClassSpec, canonicalize
from workbench.labels.fitting import FitConfig, fit_upright, min_area_yaw, pca_yaw


def box_points(rng, size=(2.0, 1.0, 0.8), yaw=0.4, n=3000, center=(1.0, -2.0, 0.4)):
    """Points on the surface of an upright box."""
    v, f = box_mesh(size, 3)
    tri = v[f]
    w = rng.dirichlet([1, 1, 1], n)
    idx = rng.integers(0, len(f), n)
    pts = np.einsum("ij,ijk->ik", w, tri[idx])
    pts = np.vstack([pts, v])  # include the corners: the box is then exactly tight
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return pts @ R.T + np.asarray(center)


def test_min_area_matches_opencv(rng):
    for _ in range(50):
        xy = rng.normal(size=(200, 2)) * rng.uniform(0.2, 3.0, 2)
        xy = xy @ np.array(
            [[math.cos(t := rng.uniform(0, 3)), -math.sin(t)], [math.sin(t), math.cos(t)]]
        )
        yaw = min_area_yaw(xy)
        local = xy @ np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        ours = float(np.prod(local.max(0) - local.min(0)))
        (_, _), (w, h), angle = cv2.minAreaRect(xy.astype(np.float32))
        assert ours <= w * h * (1 + 1e-5)  # never worse than OpenCV (float32)
        assert ours == pytest.approx(w * h, rel=1e-4)
        # OpenCV's angle convention changed between versions; compare modulo 90 degrees.
        diff = (math.degrees(yaw) - angle) % 90
        assert min(diff, 90 - diff) < 0.05


@pytest.mark.parametrize("method", ["pca", "sweep", "min_area"])
def test_methods_recover_a_clean_box(method, rng):
    pts = box_points(rng)
    fit = fit_upright(pts, FitConfig(method=method))
    truth = Box3D.from_upright([1.0, -2.0, 0.4], [2.0, 1.0, 0.8], 0.4)
    # Random surface samples tilt the principal axes by about a degree (IoU ~0.96 here) and
    # the 5-degree sweep cannot refine below its step; calipers are exact.
    threshold = 0.99 if method == "min_area" else 0.94
    assert iou_3d(fit.box, truth) > threshold
    if method == "sweep":
        assert list(fit.sweep.columns[:4]) == ["offset_deg", "yaw_deg", "volume", "footprint_area"]
        assert len(fit.sweep) == 13 and fit.box.volume == pytest.approx(fit.sweep["volume"].min())


def test_min_area_footprint_never_larger_than_sweep(rng):
    for _ in range(30):
        pts = box_points(rng, size=rng.uniform(0.3, 2, 3), yaw=rng.uniform(-3, 3), n=400)
        pts = pts + rng.normal(0, 0.02, pts.shape)
        exact = fit_upright(pts, FitConfig(method="min_area"))
        sweep = fit_upright(pts, FitConfig(method="sweep", sweep_step_deg=5))
        assert exact.footprint_area <= sweep.footprint_area * (1 + 1e-12)


def test_pca_is_fooled_by_uneven_density_the_sweep_is_not(rng):
    # Dense vertices on one end of a long box tilt the principal axis off the box axis.
    pts = box_points(rng, size=(2.0, 1.2, 0.5), yaw=0.0, n=2000, center=(0, 0, 0.25))
    dense = pts[pts[:, 0] > 0.6]
    dense = dense[dense[:, 1] > 0.2]
    pts = np.vstack([pts, np.repeat(dense, 8, axis=0) + rng.normal(0, 1e-4, (8 * len(dense), 3))])
    assert abs(math.degrees(pca_yaw(pts[:, :2]))) > 2
    truth = Box3D([0, 0, 0.25], [2.0, 1.2, 0.5])
    assert iou_3d(fit_upright(pts, FitConfig(method="min_area")).box, truth) > 0.99
    assert iou_3d(fit_upright(pts, FitConfig(method="sweep", sweep_step_deg=1)).box, truth) > 0.97


def test_robust_variant_ignores_outliers(rng):
    pts = box_points(rng)
    outliers = rng.normal([1.0, -2.0, 0.4], 3.0, (20, 3))  # 0.7 % far-away vertices
    noisy = np.vstack([pts, outliers])
    truth = Box3D.from_upright([1.0, -2.0, 0.4], [2.0, 1.0, 0.8], 0.4)
    plain = fit_upright(noisy, FitConfig(method="min_area"))
    robust = fit_upright(noisy, FitConfig(method="min_area", robust_fraction=0.02))
    assert iou_3d(plain.box, truth) < 0.5
    assert iou_3d(robust.box, truth) > 0.85


def test_tilt_sweep_levels_a_tilted_object(rng):
    from scipy.spatial.transform import Rotation

    pts = box_points(rng, yaw=0.0, center=(0, 0, 0))
    tilt = Rotation.from_euler("x", 3, degrees=True).as_matrix()
    tilted = pts @ tilt.T
    truth = Box3D([0, 0, 0], [2.0, 1.0, 0.8], tilt)
    upright = fit_upright(tilted, FitConfig(method="min_area"))
    levelled = fit_upright(
        tilted, FitConfig(method="min_area", tilt_sweep=True, tilt_range_deg=4, tilt_step_deg=1)
    )
    assert iou_3d(levelled.box, truth) > iou_3d(upright.box, truth) + 0.02
    assert iou_3d(levelled.box, truth) > 0.98


def test_fit_errors():
    with pytest.raises(ValueError, match="need"):
        fit_upright(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="method"):
        FitConfig(method="magic")
    with pytest.raises(ValueError, match="robust_fraction"):
        FitConfig(robust_fraction=0.6)


def chair_points(rng, yaw):
    """A chair: seat, legs and a backrest at +y of its own frame."""
    from data_recipes.common import placed

    parts = [placed(box_mesh((0.5, 0.5, 0.05), 2), t=(0, 0, 0.45))]
    parts += [
        placed(box_mesh((0.04, 0.04, 0.45), 0), t=(x, y, 0.225))
        for x in (-0.23, 0.23)
        for y in (-0.23, 0.23)
    ]
    parts.append(placed(box_mesh((0.5, 0.05, 0.45), 2), t=(0, 0.225, 0.7)))
    pts = np.vstack([p[0] for p in parts])
    c, s = math.cos(yaw), math.sin(yaw)
    return pts @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T


def test_canonical_front_follows_the_backrest(rng):
    spec = ClassSpec("chair", "tall_side", "1")
    for yaw in rng.uniform(-math.pi, math.pi, 12):
        pts = chair_points(rng, yaw)
        fit = fit_upright(pts, FitConfig(method="min_area"))
        box, symmetry = canonicalize(fit.box, pts, spec)
        diff = (box.yaw - yaw + math.pi) % (2 * math.pi) - math.pi
        assert abs(diff) < 1e-6 and symmetry == "1"


def test_canonical_symmetries(rng):
    pts = box_points(rng, size=(1.0, 1.0, 0.7), yaw=1.0)
    fit = fit_upright(pts, FitConfig(method="min_area"))
    box, symmetry = canonicalize(fit.box, pts, ClassSpec("table", None, "auto"))
    assert symmetry == "4" and -math.pi / 4 < box.yaw <= math.pi / 4
    assert iou_3d(box, fit.box) == pytest.approx(1.0)
    rect = box_points(rng, size=(1.6, 0.8, 0.7), yaw=2.5)
    fit = fit_upright(rect, FitConfig(method="min_area"))
    box, symmetry = canonicalize(fit.box, rect, ClassSpec("table", None, "auto"))
    assert symmetry == "2" and -math.pi / 2 < box.yaw <= math.pi / 2 and box.size[0] > box.size[1]
    from data_recipes.common import cylinder

    disc = cylinder(0.5, 0.7, 64, 2)[0]
    fit = fit_upright(disc, FitConfig(method="min_area"))
    box, symmetry = canonicalize(fit.box, disc, ClassSpec("table", None, "auto"))
    assert symmetry == "continuous" and box.yaw == 0.0
