"""Linear Kalman filters over batches of tracks (the worksite paper's Eq. 12-16; the ship
thesis' fusion filter uses the same two functions with its own F, H, Q and R).

``predict`` and ``update`` act on T tracks at once: states (T, n), covariances (T, n, n), and
per-track or shared model matrices, so a thousand tracks cost a few batched matrix products
rather than a thousand Python calls. The covariance update is the Joseph form
(I - KH) P (I - KH)^T + K R K^T: equal to Eq. 16's (I - KH) P for the optimal gain, but it
stays symmetric and positive semi-definite in floating point (filterpy's default too).

The constant-velocity model of the worksite paper (Eq. 8-11): state [position (d),
velocity (d)], F = [[I, dt I], [0, I]], H = [I, 0], and Q the discrete white-noise
acceleration model (variance q per axis: [[dt^4/4, dt^3/2], [dt^3/2, dt^2]] q), the model
of Bar-Shalom's "constant velocity" filter that the paper cites as [4].

filterpy and OpenCV's KalmanFilter hold one filter per object; no well-kept library runs a
batch of independent filters, so the batched algebra is written here (and tested against
filterpy step by step).
"""

from __future__ import annotations

import numpy as np


def _batched(matrix: np.ndarray, n_tracks: int, shape: tuple[int, int], name: str) -> np.ndarray:
    matrix = np.asarray(matrix, dtype=np.float64)
    if matrix.shape == shape:
        return np.broadcast_to(matrix, (n_tracks, *shape))
    if matrix.shape == (n_tracks, *shape):
        return matrix
    raise ValueError(f"kalman: {name} must be {shape} or ({n_tracks}, {shape[0]}, {shape[1]}), got {matrix.shape}")  # fmt: skip


def predict(
    x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 12-13 for T tracks: x (T, n), P (T, n, n), F and Q (n, n) or (T, n, n).

    Returns the predicted x (T, n) and P (T, n, n)."""
    x = np.asarray(x, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    T, n = x.shape
    F = _batched(F, T, (n, n), "F")
    Q = _batched(Q, T, (n, n), "Q")
    # Batched matmul, not three-operand einsum: einsum without a contraction plan loops over
    # all four indices at once (10x slower at 1,000 tracks).
    x_pred = (F @ x[:, :, None])[:, :, 0]
    P_pred = F @ P @ np.swapaxes(F, 1, 2) + Q
    return x_pred, P_pred


def update(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, H: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 14-16 for T tracks, each with one measurement: x (T, n), P (T, n, n), z (T, m),
    H (m, n) or (T, m, n), R (m, m) or (T, m, m).

    Returns the updated x (T, n) and P (T, n, n) (Joseph form)."""
    x = np.asarray(x, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    z = np.asarray(z, dtype=np.float64)
    T, n = x.shape
    if z.ndim != 2 or len(z) != T:
        raise ValueError(f"kalman.update: z must be ({T}, m), got {z.shape}")
    m = z.shape[1]
    H = _batched(H, T, (m, n), "H")
    R = _batched(R, T, (m, m), "R")
    if not np.all(np.isfinite(z)):
        raise ValueError("kalman.update: measurements are not finite")
    PHt = P @ np.swapaxes(H, 1, 2)  # P H^T (T, n, m)
    S = H @ PHt + R  # innovation covariance (T, m, m)
    # K = P H^T S^-1, solved rather than inverted: K^T = S^-T (P H^T)^T.
    K = np.linalg.solve(np.swapaxes(S, 1, 2), np.swapaxes(PHt, 1, 2)).swapaxes(1, 2)
    innovation = z - (H @ x[:, :, None])[:, :, 0]
    x_new = x + (K @ innovation[:, :, None])[:, :, 0]
    I_KH = np.eye(n) - K @ H
    P_new = I_KH @ P @ np.swapaxes(I_KH, 1, 2) + K @ R @ np.swapaxes(K, 1, 2)
    return x_new, P_new


def constant_velocity_transition(dt: float, dim: int = 3) -> np.ndarray:
    """F of the constant-velocity model (2 dim, 2 dim), state [position, velocity]."""
    F = np.eye(2 * dim)
    F[:dim, dim:] = dt * np.eye(dim)
    return F


def constant_velocity_process_noise(dt: float, variance: float, dim: int = 3) -> np.ndarray:
    """Q of the discrete white-noise acceleration model (2 dim, 2 dim), state [position,
    velocity]; ``variance`` is the acceleration variance per axis (m^2 / s^4)."""
    block = np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]]) * variance
    return np.kron(block, np.eye(dim))


def position_observation(dim: int = 3) -> np.ndarray:
    """H of Eq. 11: the position is observed, the velocity is not."""
    return np.hstack([np.eye(dim), np.zeros((dim, dim))])
