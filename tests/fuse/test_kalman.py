"""The batched Kalman filter against filterpy, step by step, on random sequences.

Cost: under 1 s on one test worker."""

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from workbench.fuse import kalman


def test_constant_velocity_model_matches_filterpy():
    dt, var = 0.1, 0.7
    Q = kalman.constant_velocity_process_noise(dt, var)
    ref = Q_discrete_white_noise(dim=2, dt=dt, var=var, block_size=3, order_by_dim=False)
    np.testing.assert_allclose(Q, ref, atol=1e-15)
    F = kalman.constant_velocity_transition(dt)
    np.testing.assert_allclose(F @ np.r_[1, 2, 3, 10, 20, 30.0], [2, 4, 6, 10, 20, 30])
    np.testing.assert_array_equal(kalman.position_observation(), np.hstack([np.eye(3), np.zeros((3, 3))]))  # fmt: skip


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_batch_of_filters_equals_filterpy_per_track(seed):
    rng = np.random.default_rng(seed)
    n_tracks, n_steps = 5, 30
    x = rng.normal(size=(n_tracks, 6))
    P = np.stack([np.diag(rng.uniform(0.1, 2, 6)) for _ in range(n_tracks)])
    H = kalman.position_observation()
    sigma = rng.uniform(0.05, 0.5, n_tracks)  # per-track R, as per-class noise
    accel = rng.uniform(0.01, 3.0, n_tracks)
    refs = []
    for t in range(n_tracks):
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x, kf.P, kf.H = x[t].copy(), P[t].copy(), H
        kf.R = np.eye(3) * sigma[t] ** 2
        refs.append(kf)
    for _ in range(n_steps):
        dt = rng.uniform(0.02, 0.2)
        F = kalman.constant_velocity_transition(dt)
        Q = np.stack([kalman.constant_velocity_process_noise(dt, a**2) for a in accel])
        x, P = kalman.predict(x, P, F, Q)
        observed = rng.random(n_tracks) < 0.7  # some tracks miss a measurement
        z = rng.normal(size=(n_tracks, 3)) * 3
        R = np.eye(3)[None] * (sigma**2)[:, None, None]
        idx = np.flatnonzero(observed)
        if len(idx):
            x[idx], P[idx] = kalman.update(x[idx], P[idx], z[idx], H, R[idx])
        for t, kf in enumerate(refs):
            kf.F, kf.Q = F, Q[t]
            kf.predict()
            if observed[t]:
                kf.update(z[t])
            np.testing.assert_allclose(x[t], kf.x, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(P[t], kf.P, rtol=1e-9, atol=1e-12)


def test_update_is_eq_16_for_the_optimal_gain():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6))
    P = A @ A.T + np.eye(6)
    H = kalman.position_observation()
    R = np.eye(3) * 0.2
    x_new, P_new = kalman.update(np.zeros((1, 6)), P[None], np.ones((1, 3)), H, R)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)  # Eq. 14
    np.testing.assert_allclose(x_new[0], K @ np.ones(3), atol=1e-12)  # Eq. 15
    np.testing.assert_allclose(P_new[0], (np.eye(6) - K @ H) @ P, atol=1e-12)  # Eq. 16


def test_shapes_and_errors():
    x, P = np.zeros((2, 6)), np.tile(np.eye(6), (2, 1, 1))
    with pytest.raises(ValueError, match="F must be"):
        kalman.predict(x, P, np.eye(4), np.eye(6))
    with pytest.raises(ValueError, match="z must be"):
        kalman.update(x, P, np.zeros((3, 3)), kalman.position_observation(), np.eye(3))
    with pytest.raises(ValueError, match="not finite"):
        kalman.update(x, P, np.full((2, 3), np.nan), kalman.position_observation(), np.eye(3))
    xp, Pp = kalman.predict(np.zeros((0, 6)), np.zeros((0, 6, 6)), np.eye(6), np.eye(6))
    assert xp.shape == (0, 6) and Pp.shape == (0, 6, 6)
