"""The thesis' fusion filter (Eq. 3.26-3.40) against filterpy, with its Q written out.

Cost: under 1 s on one test worker."""

import numpy as np
import pandas as pd
import pytest
from filterpy.kalman import KalmanFilter

from workbench.fuse import camera_lidar as cl


def test_process_noise_is_eq_3_37():
    dt, s = 0.1, np.array([0.1, 0.2, 0.3])
    Q = cl.process_noise(dt, s)
    expected = np.zeros((6, 6))
    for i in range(3):
        expected[i, i] = dt**4 / 4 * s[i] ** 2
        expected[i, i + 3] = expected[i + 3, i] = dt**3 / 2 * s[i] ** 2
        expected[i + 3, i + 3] = dt**2 * s[i] ** 2
    np.testing.assert_allclose(Q, expected, atol=1e-18)
    C = cl.observation(2)
    assert C.shape == (6, 6) and np.array_equal(C[:3, :3], np.eye(3)) and np.array_equal(C[3:, :3], np.eye(3))  # fmt: skip


def frame(track_id, cls, camera=None, lidar=None):
    nan = [np.nan] * 3
    c, li = camera if camera is not None else nan, lidar if lidar is not None else nan
    return {"track_id": track_id, "class": cls, "camera_yaw": c[0], "camera_x": c[1], "camera_z": c[2],
            "lidar_yaw": li[0], "lidar_x": li[1], "lidar_z": li[2]}  # fmt: skip


@pytest.mark.parametrize("seed", [0, 1])
def test_filter_equals_filterpy_with_stacked_and_single_sensors(seed):
    rng = np.random.default_rng(seed)
    config = cl.FusionConfig(dt=0.1)
    fusion = cl.FusionFilter(config)
    noise = config.sensor_noise("Cyclist")
    kf = KalmanFilter(dim_x=6, dim_z=6)
    kf.F = cl.kalman.constant_velocity_transition(0.1, 3)
    kf.Q = cl.process_noise(0.1, config.acceleration_std)
    truth = np.array([0.3, 2.0, 20.0])
    for step in range(25):
        truth = truth + [0.01, 0.3, -0.2]
        camera = truth + rng.normal(0, 0.5, 3)
        lidar = truth + rng.uniform(-0.3, 0.3, 3)
        pattern = step % 5  # both, camera only, lidar only, neither, both but no lidar yaw
        row = frame(7, "Cyclist", camera if pattern in (0, 1, 4) else None, lidar if pattern in (0, 2) else None)  # fmt: skip
        if pattern == 4:
            row = frame(7, "Cyclist", camera, [np.nan, lidar[1], lidar[2]])
        if step == 0:
            row = frame(7, "Cyclist", camera, lidar)
            kf.x = np.r_[lidar, 0, 0, 0][:, None]
            kf.P = np.diag(config.initial_variance).astype(float)
        else:
            kf.predict()
            kf.dim_z = {0: 6, 4: 5}.get(pattern, 3)  # filterpy reshapes z to dim_z
            if pattern == 0:
                kf.update(np.r_[camera, lidar][:, None], R=np.diag(noise.camera + noise.lidar), H=cl.observation(2))  # fmt: skip
            elif pattern == 1:
                kf.update(camera[:, None], R=np.diag(noise.camera), H=cl.observation(1))
            elif pattern == 2:
                kf.update(lidar[:, None], R=np.diag(noise.lidar), H=cl.observation(1))
            elif pattern == 4:
                mask = np.array([True] * 4 + [True, True])
                mask[3] = False
                R = np.diag(np.r_[noise.camera, noise.lidar][mask])
                kf.update(np.r_[camera, lidar[1:]][:, None], R=R, H=cl.observation(2)[mask])
        states = fusion.step(pd.DataFrame([row]))
        if pattern == 3 and step:
            assert states["sensors"].iloc[0] == ""
        np.testing.assert_allclose(
            fusion.x[0], kf.x[:, 0], rtol=1e-9, atol=1e-12, err_msg=f"step {step}"
        )
        np.testing.assert_allclose(fusion.P[0], kf.P, rtol=1e-9, atol=1e-12)


def test_yaw_is_unwrapped_across_pi():
    fusion = cl.FusionFilter(cl.FusionConfig())
    for k in range(12):
        yaw = np.pi - 0.2 + 0.05 * k  # crosses +pi into -pi
        yaw = (yaw + np.pi) % (2 * np.pi) - np.pi
        states = fusion.step(pd.DataFrame([frame(1, "Car", [yaw, 0, 10], [yaw, 0, 10])]))
    continuous = np.pi - 0.2 + 0.55  # the last measurement, unwrapped
    assert abs(fusion.x[0, 0] - continuous) < 0.1  # the state follows across +-pi
    assert abs(states["yaw"].iloc[0] - (continuous - 2 * np.pi)) < 0.1  # reported wrapped
    assert abs(fusion.x[0, 3]) < 1.0  # no 2 pi jump became a yaw rate


def test_tracks_drop_after_misses_and_bad_input_raises():
    fusion = cl.FusionFilter(cl.FusionConfig(max_misses=2))
    fusion.step(pd.DataFrame([frame(1, "Car", [0, 0, 10])]))
    for _ in range(2):
        assert len(fusion.step(pd.DataFrame([frame(2, "Car", [0, 1, 10])]))) == 2
    assert fusion.step(pd.DataFrame([frame(2, "Car", [0, 1, 10])]))["track_id"].tolist() == [2]
    states = fusion.step(pd.DataFrame([frame(2, "Car", [np.nan, 2, 10], [np.nan, 2, 10])]))
    assert states["sensors"].tolist() == ["camera+lidar"] and states["x"].iloc[0] > 1  # yaw missing
    with pytest.raises(ValueError, match="missing columns"):
        fusion.step(pd.DataFrame({"track_id": [1]}))
    with pytest.raises(ValueError, match="default"):
        cl.FusionConfig(noise={})


def test_fuse_sequence_runs_frame_by_frame():
    rows = [dict(frame(1, "Car", [0, 0.1 * f, 10], [0, 0.1 * f, 10]), frame_id=f) for f in range(5)]
    states = cl.fuse_sequence(pd.DataFrame(rows))
    assert states["frame_id"].tolist() == [0, 1, 2, 3, 4]
    assert states["x"].iloc[-1] == pytest.approx(0.4, abs=0.05)


def test_half_turn_period_ignores_flipped_yaws():
    config = cl.FusionConfig(yaw_period=np.pi)
    fusion = cl.FusionFilter(config)
    for k in range(10):
        yaw = 0.5 + (np.pi if k % 3 == 1 else 0.0)  # every third measurement flipped
        fusion.step(pd.DataFrame([frame(1, "Car", [yaw, 0, 10], [yaw, 0, 10])]))
    assert abs(fusion.x[0, 0] - 0.5) < 1e-6
    np.testing.assert_allclose(cl.unwrap_to(np.array([3.5]), np.array([0.3]), np.pi), [3.5 - np.pi])
