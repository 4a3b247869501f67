"""make_rig: realistic, varied cameras on one or two rings, every one seeing the whole volume."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.camera_model import distortion_valid_radius, points_in_camera, project_points
from mocap.synth.rig import look_at, make_rig

VOLUMES = [([-1, -1, 0], [1, 1, 2]), ([-0.4, -5.0, 0], [0.4, 0.3, 1.6]), ([2, 3, 0], [2.6, 3.5, 1.9])]


def corners(lo, hi, pad=0.1):
    lo, hi = np.asarray(lo, float) - pad, np.asarray(hi, float) + pad
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


@pytest.mark.parametrize("n", [1, 4, 8, 13, 32])
@pytest.mark.parametrize("vol", VOLUMES)
def test_every_camera_sees_the_volume(vol, n):
    lo, hi = vol
    rig = make_rig(lo, hi, n_cameras=n, seed=n)
    assert rig.n_cameras == n and rig.names[0] == "cam01"
    X = corners(lo, hi)
    assert np.all(points_in_camera(rig, X) > 0)
    uv = project_points(rig, X)  # (8, C, 2)
    w, h = rig.sizes[:, 0], rig.sizes[:, 1]
    assert np.all((uv[..., 0] >= 0.05 * w - 1e-6) & (uv[..., 0] <= 0.95 * w + 1e-6))
    assert np.all((uv[..., 1] >= 0.05 * h - 1e-6) & (uv[..., 1] <= 0.95 * h + 1e-6))
    centre = (np.asarray(lo) + hi) / 2
    d = np.hypot(*(rig.centers - centre)[:, :2].T)
    assert np.all(d >= 2.0 - 1e-9)
    assert np.all(d >= np.hypot(*(np.asarray(hi) - lo)[:2]) / 2)  # outside the volume


def test_intrinsics_and_poses_are_realistic():
    rig = make_rig([-1, -1, 0], [1, 1, 2], n_cameras=32, seed=3)
    fx, fy = rig.K[:, 0, 0], rig.K[:, 1, 1]
    assert np.all((fx >= 1150) & (fx <= 2000)) and np.ptp(fx) > 300  # varies per camera
    assert np.all(np.abs(fy / fx - 1) < 0.005)
    cx, cy = rig.K[:, 0, 2], rig.K[:, 1, 2]
    assert np.all(np.abs(cx - 1023.5) <= 0.02 * 2048) and np.all(np.abs(cy - 543.5) <= 0.02 * 1088)
    assert np.ptp(cx) > 5
    k1, k2, p1, p2, k3 = rig.dist.T
    assert np.all((k1 >= -0.3) & (k1 <= 0.1)) and np.all(np.abs(k2) < 0.15) and np.all(np.abs(k3) <= 0.01)
    for p in (p1, p2):
        assert np.all((np.abs(p) >= 1e-4 * 0.999) & (np.abs(p) <= 1e-3 * 1.001))
    assert np.all(rig.K[:, 0, 1] == 0) and np.all(rig.K[:, 2] == [0, 0, 1])
    # radial model monotonic well beyond the image corners
    corner = np.hypot(np.maximum(cx, 2047 - cx) / fx, np.maximum(cy, 1087 - cy) / fy)
    assert np.all(distortion_valid_radius(rig.dist) >= 1.5 * corner)
    # heights 1.5-3 m, looking slightly down, two rings (lower and upper) alternating
    z = rig.centers[:, 2]
    assert np.all((z >= 1.5) & (z <= 3.0))
    assert np.all(z[0::2] <= 2.1) and np.all(z[1::2] >= 2.4)
    axis = rig.R[:, 2]  # optical axes in the world
    tilt = np.degrees(np.arcsin(-axis[:, 2]))
    assert np.all((tilt > 0) & (tilt < 35))
    # image "up" is world up, up to the small roll
    down = rig.R[:, 1]
    assert np.all(down[:, 2] < -0.8)
    az = np.sort(np.arctan2(rig.centers[:, 1], rig.centers[:, 0]))
    assert np.diff(np.concatenate([az, az[:1] + 2 * np.pi])).max() < 2 * 2 * np.pi / 32  # spread around


def test_single_ring_up_to_12_and_resolution():
    rig = make_rig([-1, -1, 0], [1, 1, 2], n_cameras=12, resolution=(1280, 720), seed=9)
    np.testing.assert_array_equal(rig.sizes, [[1280, 720]] * 12)
    assert np.all((rig.K[:, 0, 0] >= 0.58 * 1280 - 1e-9) & (rig.K[:, 0, 0] <= 0.95 * 1280 + 1e-9))
    X = corners([-1, -1, 0], [1, 1, 2])
    uv = project_points(rig, X)
    assert np.all((uv[..., 0] > 0) & (uv[..., 0] < 1279) & (uv[..., 1] > 0) & (uv[..., 1] < 719))


def test_deterministic_and_seeded():
    a = make_rig([-1, -1, 0], [1, 1, 2], 8, seed=4)
    b = make_rig([-1, -1, 0], [1, 1, 2], 8, seed=4)
    c = make_rig([-1, -1, 0], [1, 1, 2], 8, seed=5)
    for k in ("K", "dist", "rvec", "tvec"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert not np.array_equal(a.K, c.K)


def test_bad_requests():
    with pytest.raises(ValueError, match="1 to 32"):
        make_rig([0, 0, 0], [1, 1, 1], 0)
    with pytest.raises(ValueError, match="1 to 32"):
        make_rig([0, 0, 0], [1, 1, 1], 33)
    with pytest.raises(ValueError, match="volume_min"):
        make_rig([0, 0, 0], [1, -1, 1], 8)
    with pytest.raises(ValueError, match="volume_min"):
        make_rig([0, 0, np.nan], [1, 1, 1], 8)


def test_look_at_axes():
    rv = look_at([[0, -5, 1.0]], [[0, 0, 1.0]])
    from mocap.rotations import quat_from_rotvec, quat_to_matrix

    R = quat_to_matrix(quat_from_rotvec(rv))[0]
    np.testing.assert_allclose(R, [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)  # x right, y down, z fwd
