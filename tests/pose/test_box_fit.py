"""The closest box to 9 predicted points: exact projections (OpenCV's, with and without lens
distortion) give back their box up to the scale the projection does not see; noisy ones are
moved towards the truth, by the share of the noise a box's 8 seen degrees of freedom leave
out of 18 numbers; a point weighted by a large expected error follows the others; bad input
is refused; the localisation's predictor keeps the network's
points beside the fitted ones.

Cost: under 1 s on one test worker."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.helpers import random_rotation
from workbench.pose.box_fit import UNIT_POINTS, fit_box_points, fit_predictions
from workbench.structs import Camera, Distortion, Intrinsics

INTRINSICS = Intrinsics(600.0, 605.0, 322.0, 238.0, 640, 480)
LENS = Distortion(-0.25, 0.08, 0.001, -0.0005, -0.01)


def _box(rng):
    """A box a few metres in front of the camera: rotation, centre, size (camera frame)."""
    return random_rotation(rng), rng.uniform([-0.6, -0.4, 3.0], [0.6, 0.4, 5.0]), rng.uniform(0.4, 2.0, 3)  # fmt: skip


def _opencv_points(R, center, size, camera):
    """The box's 9 points projected by cv2.projectPoints."""
    rvec = Rotation.from_matrix(R).as_rotvec()
    uv, _ = cv2.projectPoints(UNIT_POINTS * size, rvec, center, camera.intrinsics.K,
                              camera.distortion.coeffs)  # fmt: skip
    return uv.reshape(9, 2)


@pytest.mark.parametrize("lens", [Distortion(), LENS], ids=["pinhole", "distorted"])
def test_an_exact_projection_gives_back_its_box_up_to_scale(rng, lens):
    camera = Camera(INTRINSICS, lens)
    for _ in range(10):
        R, center, size = _box(rng)
        points = _opencv_points(R, center, size, camera)
        fit = fit_box_points(points, camera)
        np.testing.assert_allclose(fit.points, points, atol=1e-6)
        assert fit.rms_px < 1e-6
        scale = np.linalg.norm(fit.center) / np.linalg.norm(center)
        np.testing.assert_allclose(fit.center, scale * center, rtol=1e-6)
        np.testing.assert_allclose(fit.size, scale * size, rtol=1e-6)
        np.testing.assert_allclose(fit.R, R, atol=1e-6)
        np.testing.assert_allclose(np.prod(fit.size), 1.0, rtol=1e-9)  # the held degree of freedom


def test_noisy_points_move_towards_the_truth_by_the_unseen_share(rng):
    # A least-squares fit of 8 parameters to 18 numbers keeps about 8/18 of the noise's
    # variance: the rms distance to the truth shrinks by about sqrt(8 / 18) = 0.67.
    camera = Camera(INTRINSICS, LENS)
    noisy_sq, fitted_sq = [], []
    for _ in range(200):
        R, center, size = _box(rng)
        truth = _opencv_points(R, center, size, camera)
        noisy = truth + rng.normal(0, 2.0, truth.shape)
        fit = fit_box_points(noisy, camera)
        noisy_sq.append(np.sum((noisy - truth) ** 2))
        fitted_sq.append(np.sum((fit.points - truth) ** 2))
        # The fit's own residual is the part of the noise it leaves out.
        np.testing.assert_allclose(
            fit.rms_px, np.sqrt(np.mean(np.sum((fit.points - noisy) ** 2, 1)))
        )
    ratio = np.sqrt(np.mean(fitted_sq) / np.mean(noisy_sq))
    assert abs(ratio - np.sqrt(8 / 18)) < 0.05


def test_a_point_of_a_large_expected_error_follows_the_others(rng):
    # One point 40 px off: weighted by its expected error, the other 8 points (16 numbers
    # for the box's 8 seen degrees of freedom) give the box back, and the point with it;
    # weighted alike, the one point pulls every other off the truth.
    camera = Camera(INTRINSICS, LENS)
    for _ in range(5):
        truth = _opencv_points(*_box(rng), camera)
        corrupted = truth.copy()
        corrupted[5] += [28.0, -28.0]
        sigma = np.ones(9)
        sigma[5] = 1e6
        np.testing.assert_allclose(
            fit_box_points(corrupted, camera, sigma).points, truth, atol=1e-3
        )
        alike = fit_box_points(corrupted, camera).points
        assert np.linalg.norm(np.delete(alike - truth, 5, axis=0), axis=1).max() > 1.0
        # Only the sigmas' ratios count: the same fit at any common scale.
        np.testing.assert_allclose(fit_box_points(corrupted, camera, 7.0 * sigma).points,
                                   fit_box_points(corrupted, camera, sigma).points, atol=1e-6)  # fmt: skip


def test_bad_points_are_refused_with_a_reason_or_none(rng):
    camera = Camera(INTRINSICS)
    with pytest.raises(ValueError, match=r"points must be \(9, 2\)"):
        fit_box_points(np.zeros((8, 2)), camera)
    points = _opencv_points(*_box(rng), camera)
    for sigma in (np.ones(8), np.r_[np.ones(8), 0.0], np.r_[np.ones(8), np.nan]):
        with pytest.raises(ValueError, match="point_sigma must be 9 positive numbers"):
            fit_box_points(points, camera, sigma)
    points[3, 0] = np.nan
    assert fit_box_points(points, camera) is None


def test_the_predictor_keeps_the_networks_points_beside_the_fitted_ones(rng):
    camera = Camera(INTRINSICS, LENS)
    truth = _opencv_points(*_box(rng), camera)
    noisy = truth + rng.normal(0, 2.0, truth.shape)
    broken = np.full((9, 2), np.nan)
    found = [{"class": 0, "score": 0.9, "points": noisy}, {"class": 1, "score": 0.5, "points": broken}]  # fmt: skip
    fitted, refused = fit_predictions(found, camera)
    np.testing.assert_array_equal(fitted["network_points"], noisy)
    np.testing.assert_allclose(fitted["points"], fit_box_points(noisy, camera).points)
    assert fitted["class"] == 0 and fitted["score"] == 0.9
    assert refused is found[1] and "network_points" not in refused
