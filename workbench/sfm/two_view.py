"""Two-view reconstruction as the SfM paper (section III): denoise, FAST features, FLANN
matching, RANSAC fundamental matrix, E = K2^T F K1, pose, triangulation, point filters.

Every step is OpenCV's (median / Gaussian blur, FAST, ORB or SIFT descriptors, FLANN with
LSH or k-d trees, findFundamentalMat, findEssentialMat, recoverPose, triangulatePoints);
what is written here is the glue and the bookkeeping the paper's Table I reports (features
detected, matched, inliers), plus the point filters of section III-F with a reason per
dropped point. Pixels are undistorted with ``camera.undistort_pixels`` (iterated to
convergence) before any epipolar geometry, so RANSAC thresholds are in undistorted pixels.

FAST has no descriptor of its own; the paper does not say which it paired with FLANN.
ORB's descriptor (steered BRIEF) is the binary one OpenCV ships without its contrib
modules, so ``descriptor="orb"`` is the BRIEF family here, matched with FLANN's LSH index.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from workbench.camera import project_camera_points, undistort_pixels
from workbench.sfm.calibrate import as_gray
from workbench.sfm.meshing import delaunay_faces
from workbench.structs import Camera, Mesh
from workbench.transforms import pose_from_Rt

DETECTORS = ("fast", "orb", "sift")
DESCRIPTORS = ("orb", "sift")
ESSENTIAL = ("fundamental", "direct")
# OpenCV's robust estimators by name: plain RANSAC (the paper's), USAC with local
# optimisation and a final least-squares fit of the inliers (the default), MAGSAC++.
ROBUST = {"ransac": "RANSAC", "usac_accurate": "USAC_ACCURATE", "magsac": "USAC_MAGSAC"}
POINT_COLUMNS = ("x", "y", "z", "u1", "v1", "u2", "v2", "error_px", "r", "g", "b", "reason")


@dataclass(frozen=True)
class TwoViewConfig:
    """Every step of the two-view pipeline, switchable. ``TwoViewConfig.paper()`` is the
    paper's pipeline (median 9, Gaussian 5 x 5, FAST, RANSAC F then E = K2^T F K1); the
    defaults are what measured best on the real and the reef pairs (see the README's
    two-view tables): no filter (the Gaussian alone helps on the full-size reef frames
    but costs the small ones their features; the median erases faint texture), a low
    FAST threshold, and the five-point essential matrix under OpenCV's USAC with local
    optimisation.

    median_kernel / gaussian_kernel: filter sizes (odd; 0 turns the filter off). detector: "fast" (the paper), "orb" or "sift";
    descriptor: "orb" (binary, LSH) or "sift" (float, k-d tree). fast_threshold: FAST's
    intensity threshold; max_features keeps the strongest responses. ratio: Lowe's ratio
    test on the two nearest neighbours. essential: "fundamental" (RANSAC F, then
    E = K2^T F K1, the paper) or "direct" (OpenCV's five-point findEssentialMat with RANSAC
    on undistorted normalised points). robust: OpenCV's estimator for either ("ransac",
    "usac_accurate": USAC with local optimisation and a final fit over the inliers, or
    "magsac"); ransac_px, ransac_confidence: its threshold (undistorted pixels) and
    confidence. Point filters: max_reprojection_px (either view),
    isolation (mean distance to ``isolation_neighbours`` nearest points above
    ``isolation_factor`` times the median of that: a locally isolated point).
    max_edge_factor: Delaunay triangles with a 3D edge longer than this times the median
    edge are cut (0 keeps all). flann_checks: FLANN's search effort; seed: of OpenCV's
    RNG, which FLANN and RANSAC draw from (same config, same matches and pose)."""

    median_kernel: int = 0
    gaussian_kernel: int = 0
    detector: str = "fast"
    descriptor: str = "orb"
    fast_threshold: int = 5
    max_features: int = 8000
    ratio: float = 0.8
    essential: str = "direct"
    robust: str = "usac_accurate"
    ransac_px: float = 1.0
    ransac_confidence: float = 0.999
    max_reprojection_px: float = 2.0
    isolation_neighbours: int = 8
    isolation_factor: float = 3.0
    max_edge_factor: float = 4.0
    flann_checks: int = 64
    seed: int = 0

    @classmethod
    def paper(cls, **changes) -> TwoViewConfig:
        """The SfM paper's pipeline: median 9, Gaussian 5 x 5, FAST, E from RANSAC's F."""
        steps = {
            "median_kernel": 9, "gaussian_kernel": 5, "essential": "fundamental",
            "robust": "ransac",
        }  # fmt: skip
        return cls(**{**steps, **changes})

    def __post_init__(self) -> None:
        for name in ("median_kernel", "gaussian_kernel"):
            k = getattr(self, name)
            if k < 0 or (k and k % 2 == 0) or k == 1:
                raise ValueError(f"TwoViewConfig.{name} must be 0 (off) or odd >= 3, got {k}")
        if self.detector not in DETECTORS:
            raise ValueError(
                f"TwoViewConfig.detector must be one of {DETECTORS}, got {self.detector!r}"
            )
        if self.descriptor not in DESCRIPTORS:
            raise ValueError(
                f"TwoViewConfig.descriptor must be one of {DESCRIPTORS}, got {self.descriptor!r}"
            )
        if self.essential not in ESSENTIAL:
            raise ValueError(
                f"TwoViewConfig.essential must be one of {ESSENTIAL}, got {self.essential!r}"
            )
        if self.robust not in ROBUST:
            raise ValueError(
                f"TwoViewConfig.robust must be one of {tuple(ROBUST)}, got {self.robust!r}"
            )
        if not 0 < self.ratio <= 1:
            raise ValueError(f"TwoViewConfig.ratio must be in (0, 1], got {self.ratio}")
        for name in ("ransac_px", "max_reprojection_px", "isolation_factor"):
            if not getattr(self, name) > 0:
                raise ValueError(f"TwoViewConfig.{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.ransac_confidence < 1:
            raise ValueError(
                f"TwoViewConfig.ransac_confidence must be in (0, 1), got {self.ransac_confidence}"
            )
        if self.max_features < 8 or self.isolation_neighbours < 1:
            raise ValueError("TwoViewConfig: max_features >= 8 and isolation_neighbours >= 1")


@dataclass(frozen=True, eq=False)
class TwoViewResult:
    """What the pipeline found. keypoints1 / keypoints2 (N_i, 2) detected pixels; matches
    (M, 2) indices into them after the ratio test; inliers (M,) bool (RANSAC and in front
    of both cameras); T_cam2_from_cam1 (4, 4) with |t| = 1 (or the given baseline);
    points: one row per inlier match (POINT_COLUMNS, camera-1 frame; ``reason`` says why
    a point was dropped, "" when kept); mesh: the kept points with Delaunay faces."""

    config: TwoViewConfig
    keypoints1: np.ndarray
    keypoints2: np.ndarray
    matches: np.ndarray
    inliers: np.ndarray
    T_cam2_from_cam1: np.ndarray
    points: pd.DataFrame
    mesh: Mesh
    scaled: bool
    counts: dict = field(default_factory=dict)

    @property
    def kept(self) -> pd.DataFrame:
        return self.points[self.points["reason"] == ""]


def preprocess(image: np.ndarray, config: TwoViewConfig) -> np.ndarray:
    """(H, W) uint8: the grey image after the median then the Gaussian filter (either off)."""

    gray = as_gray(image)
    if config.median_kernel:
        gray = cv2.medianBlur(gray, config.median_kernel)
    if config.gaussian_kernel:
        k = config.gaussian_kernel
        gray = cv2.GaussianBlur(gray, (k, k), 0)
    return gray


def detect_features(gray: np.ndarray, config: TwoViewConfig) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints (N, 2) pixels and descriptors (N, D) (uint8 for ORB, float32 for SIFT), the
    ``max_features`` strongest, sorted by response then position (deterministic)."""

    if config.detector == "fast":
        detector = cv2.FastFeatureDetector_create(config.fast_threshold, True)
    elif config.detector == "orb":
        detector = cv2.ORB_create(nfeatures=config.max_features)
    else:
        detector = cv2.SIFT_create(nfeatures=config.max_features)
    keypoints = detector.detect(gray, None)
    keypoints = sorted(keypoints, key=lambda k: (-k.response, k.pt[1], k.pt[0]))
    keypoints = keypoints[: config.max_features]
    if config.descriptor == "orb":
        extractor = cv2.ORB_create(nfeatures=config.max_features)
    else:
        extractor = cv2.SIFT_create()
    # The extractor drops keypoints too near the border for its patch.
    keypoints, descriptors = extractor.compute(gray, keypoints)
    if descriptors is None or not keypoints:
        dim, dtype = (32, np.uint8) if config.descriptor == "orb" else (128, np.float32)
        return np.zeros((0, 2)), np.zeros((0, dim), dtype)
    points = np.array([k.pt for k in keypoints], np.float64)
    return points, descriptors


def match_features(desc1: np.ndarray, desc2: np.ndarray, config: TwoViewConfig) -> np.ndarray:
    """(M, 2) index pairs passing the ratio test, FLANN (LSH for binary descriptors, k-d
    trees for SIFT), each query's best match only."""

    if len(desc1) < 2 or len(desc2) < 2:
        return np.zeros((0, 2), np.int64)
    if desc1.dtype == np.uint8:
        index = {"algorithm": 6, "table_number": 6, "key_size": 12, "multi_probe_level": 1}
    else:
        index = {"algorithm": 1, "trees": 5}
        desc1, desc2 = desc1.astype(np.float32), desc2.astype(np.float32)
    cv2.setRNGSeed(config.seed)
    matcher = cv2.FlannBasedMatcher(index, {"checks": config.flann_checks})
    pairs = []
    for candidates in matcher.knnMatch(desc1, desc2, k=2):
        if len(candidates) < 2:
            continue  # LSH may find a single neighbour: no ratio to test
        best, second = candidates
        if best.distance < config.ratio * second.distance:
            pairs.append((best.queryIdx, best.trainIdx))
    return np.array(pairs, np.int64).reshape(-1, 2)


def _pixels(camera: Camera, xy: np.ndarray) -> np.ndarray:
    K = camera.intrinsics
    return np.stack([xy[:, 0] * K.fx + K.cx, xy[:, 1] * K.fy + K.cy], axis=1)


def relative_pose(
    uv1: np.ndarray, uv2: np.ndarray, camera1: Camera, camera2: Camera, config: TwoViewConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """From matched distorted pixels (M, 2) each: (T_cam2_from_cam1 (4, 4) with |t| = 1,
    ransac_inliers (M,) bool, inliers (M,) bool: RANSAC's inliers in front of both cameras).
    Raises ValueError when fewer than 8 matches are given or no pose is found."""

    if len(uv1) < 8:
        raise ValueError(f"relative_pose: {len(uv1)} matches; at least 8 are needed")
    xy1 = undistort_pixels(camera1, uv1)
    xy2 = undistort_pixels(camera2, uv2)
    finite = np.all(np.isfinite(xy1), axis=1) & np.all(np.isfinite(xy2), axis=1)
    n1, n2 = xy1[finite], xy2[finite]
    cv2.setRNGSeed(config.seed)  # RANSAC draws from OpenCV's RNG: same seed, same pose
    robust = getattr(cv2, ROBUST[config.robust])
    try:
        if config.essential == "fundamental":
            p1, p2 = _pixels(camera1, n1), _pixels(camera2, n2)
            F, mask = cv2.findFundamentalMat(
                p1, p2, robust, config.ransac_px, config.ransac_confidence
            )
            E = (
                None
                if F is None or F.shape != (3, 3)
                else (camera2.intrinsics.K.T @ F @ camera1.intrinsics.K)
            )
        else:
            focal = 0.5 * (camera1.intrinsics.fx + camera1.intrinsics.fy)
            E, mask = cv2.findEssentialMat(
                n1, n2, np.eye(3), robust, config.ransac_confidence, config.ransac_px / focal
            )
            # Several solutions come stacked (3k, 3); recoverPose's cheirality test on the
            # first is OpenCV's own choice too.
            E = None if E is None or E.shape[1:] != (3,) or len(E) < 3 else E[:3]
    except cv2.error as err:  # degenerate samples (for example all points on a line)
        raise ValueError(f"relative_pose: RANSAC failed ({err.err})") from err
    if E is None:
        raise ValueError(f"relative_pose: RANSAC found no {config.essential} matrix")
    ransac = mask.ravel().astype(bool)
    _, R, t, pose_mask = cv2.recoverPose(E, n1, n2, np.eye(3), mask=mask.copy())
    front = pose_mask.ravel().astype(bool)
    ransac_all = np.zeros(len(uv1), bool)
    inliers = np.zeros(len(uv1), bool)
    ransac_all[np.flatnonzero(finite)] = ransac
    inliers[np.flatnonzero(finite)] = ransac & front
    if inliers.sum() < 5:
        raise ValueError(f"relative_pose: {int(inliers.sum())} inliers in front of both cameras")
    t = t.ravel() / np.linalg.norm(t)
    return pose_from_Rt(R, t), ransac_all, inliers


def triangulate(
    uv1: np.ndarray, uv2: np.ndarray, camera1: Camera, camera2: Camera, T_cam2_from_cam1
) -> np.ndarray:
    """(M, 3) points in camera 1's frame from matched distorted pixels (linear triangulation,
    OpenCV's triangulatePoints, on undistorted normalised coordinates)."""

    xy1 = undistort_pixels(camera1, uv1)
    xy2 = undistort_pixels(camera2, uv2)
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.asarray(T_cam2_from_cam1, np.float64)[:3]
    X = cv2.triangulatePoints(P1, P2, xy1.T, xy2.T)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (X[:3] / X[3]).T


def filter_points(
    points: np.ndarray,
    uv1: np.ndarray,
    uv2: np.ndarray,
    camera1: Camera,
    camera2: Camera,
    T_cam2_from_cam1: np.ndarray,
    config: TwoViewConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """(reasons (M,) str: "" kept, "behind camera", "reprojection" or "isolated"; errors (M,)
    the larger reprojection error of the two views in pixels, distortion included)."""

    reasons = np.full(len(points), "", dtype=object)
    in2 = points @ T_cam2_from_cam1[:3, :3].T + T_cam2_from_cam1[:3, 3]
    finite = np.all(np.isfinite(points), axis=1)
    behind = (
        ~finite | (np.where(finite, points[:, 2], -1) <= 0) | (np.where(finite, in2[:, 2], -1) <= 0)
    )
    reasons[behind] = "behind camera"
    errors = np.full(len(points), np.inf)
    ok = ~behind
    if ok.any():
        proj1, _ = project_camera_points(camera1, points[ok])
        proj2, _ = project_camera_points(camera2, in2[ok])
        e1 = np.linalg.norm(proj1 - uv1[ok], axis=1)
        e2 = np.linalg.norm(proj2 - uv2[ok], axis=1)
        errors[ok] = np.maximum(e1, e2)
    far = ok & ~(errors <= config.max_reprojection_px)
    reasons[far] = "reprojection"
    rest = np.flatnonzero(reasons == "")
    k = config.isolation_neighbours
    if len(rest) > k + 1:
        distances, _ = cKDTree(points[rest]).query(points[rest], k=k + 1)
        spread = distances[:, 1:].mean(axis=1)
        isolated = spread > config.isolation_factor * np.median(spread)
        reasons[rest[isolated]] = "isolated"
    return reasons, errors


def _colors(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    h, w = image.shape[:2]
    u = np.clip(np.rint(uv[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.rint(uv[:, 1]).astype(int), 0, h - 1)
    pixels = image[v, u]
    return np.repeat(pixels[:, None], 3, axis=1) if pixels.ndim == 1 else pixels[:, :3]


def reconstruct_two_view(
    image1: np.ndarray,
    image2: np.ndarray,
    camera1: Camera,
    camera2: Camera | None = None,
    config: TwoViewConfig | None = None,
    baseline: float | None = None,
) -> TwoViewResult:
    """The paper's pipeline on two images (H, W) grey or (H, W, 3) RGB uint8 of calibrated
    cameras (``camera2`` defaults to ``camera1``: one camera moved). ``baseline`` (metres)
    scales the translation; without it the scale is arbitrary (|t| = 1).
    Raises ValueError when too few matches or inliers are found to give a pose."""
    config = config or TwoViewConfig()
    camera2 = camera2 or camera1
    for name, image, camera in (("image1", image1, camera1), ("image2", image2, camera2)):
        K = camera.intrinsics
        if np.shape(image)[:2] != (K.height, K.width):
            raise ValueError(
                f"{name} is {np.shape(image)[1]}x{np.shape(image)[0]} but its camera is "
                f"{K.width}x{K.height}"
            )
    if baseline is not None and not baseline > 0:
        raise ValueError(f"baseline must be > 0 metres, got {baseline}")
    kp1, desc1 = detect_features(preprocess(image1, config), config)
    kp2, desc2 = detect_features(preprocess(image2, config), config)
    matches = match_features(desc1, desc2, config)
    counts = {"features1": len(kp1), "features2": len(kp2), "matched": len(matches)}
    if len(matches) < 8:
        raise ValueError(
            f"two-view: {len(matches)} matches between {len(kp1)} and {len(kp2)} features; "
            "at least 8 are needed (try another detector, a lower fast_threshold or no filters)"
        )
    uv1, uv2 = kp1[matches[:, 0]], kp2[matches[:, 1]]
    T, ransac, inliers = relative_pose(uv1, uv2, camera1, camera2, config)
    if baseline is not None:
        T[:3, 3] *= baseline
    counts.update(
        ransac_inliers=int(ransac.sum()),
        inliers=int(inliers.sum()),
        inlier_pct=100.0 * inliers.sum() / len(matches),
    )
    a, b = uv1[inliers], uv2[inliers]
    points = triangulate(a, b, camera1, camera2, T)
    reasons, errors = filter_points(points, a, b, camera1, camera2, T, config)
    rgb = _colors(image1, a)
    table = pd.DataFrame(
        {
            "x": points[:, 0], "y": points[:, 1], "z": points[:, 2],
            "u1": a[:, 0], "v1": a[:, 1], "u2": b[:, 0], "v2": b[:, 1],
            "error_px": errors, "r": rgb[:, 0], "g": rgb[:, 1], "b": rgb[:, 2],
            "reason": reasons.astype(str),
        }
    )  # fmt: skip
    kept = table[table["reason"] == ""]
    counts["points"] = len(kept)
    vertices = kept[["x", "y", "z"]].to_numpy()
    faces = delaunay_faces(kept[["u1", "v1"]].to_numpy(), vertices, config.max_edge_factor)
    colors = kept[["r", "g", "b"]].to_numpy(np.uint8)
    mesh = Mesh(vertices, faces, vertex_colors=colors)
    return TwoViewResult(
        config, kp1, kp2, matches, inliers, T, table, mesh, baseline is not None, counts
    )
