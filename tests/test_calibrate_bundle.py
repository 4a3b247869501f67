"""Bundle adjustment: the analytic Jacobian against JAX autodiff, residuals against cv2.projectPoints, the
solver against exact synthetic data, the robust loss against outliers."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mocap.calibrate.bundle import (
    BAProblem,
    BoardObs,
    WandObs,
    board_residuals,
    bundle_adjust,
    cam_vector,
    rotation_matrix,
    wand_residuals,
)


def _random_problem(rng, C=3, P=4, N=200, F=5, M=60):
    K = np.zeros((C, 3, 3))
    K[:, 0, 0] = rng.uniform(900, 1500, C)
    K[:, 1, 1] = K[:, 0, 0] * rng.uniform(0.99, 1.01, C)
    K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = rng.uniform(600, 700, C), rng.uniform(300, 400, C), 1.0
    dist = np.column_stack([rng.uniform(-0.3, 0.1, C), rng.uniform(-0.05, 0.1, C),
                            rng.normal(0, 1e-3, (C, 2)),
                            rng.uniform(-0.01, 0.01, C)])
    rv = rng.normal(0, 0.3, (C, 3))
    rv[0] = 0.0  # the Jacobian at the identity rotation (series branch)
    cams = cam_vector(K, dist, rv, np.column_stack([rng.normal(0, 0.2, (C, 2)), rng.uniform(3, 5, C)]))
    poses = np.column_stack([rng.normal(0, 0.5, (P, 3)), rng.normal(0, 0.3, (P, 2)), rng.normal(0, 0.2, P)])
    b = BoardObs(rng.integers(0, C, N), rng.integers(0, P, N), np.column_stack([rng.uniform(0, 0.8, (N, 2)),
                                                                                 np.zeros(N)]),
                 rng.uniform(0, 1000, (N, 2)))
    wc = rng.normal(0, 0.3, (F, 3))
    wd = rng.normal(0, 1, (F, 3))
    wd /= np.linalg.norm(wd, axis=1, keepdims=True)
    w = WandObs(rng.integers(0, C, M), rng.integers(0, F, M), rng.choice([-0.23, -0.03, 0.27], M),
                rng.uniform(0, 1000, (M, 2)))
    return cams, poses, b, wc, wd, w


def _jax_board(cams, poses, obs):
    """Reference residuals written with mocap.camera_model (JAX), differentiated by jax.jacfwd."""
    from mocap._jax import configure_jax

    jax = configure_jax()
    import jax.numpy as jnp

    from mocap.camera_model import project_points

    def one(cp, pose, obj, xy):
        K = jnp.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
        K = K.at[0, 0].set(cp[6]).at[1, 1].set(cp[7]).at[0, 2].set(cp[8]).at[1, 2].set(cp[9])
        X = rotation_matrix(pose[:3]) @ obj + pose[3:]
        p = {"K": K[None], "dist": cp[None, 10:15], "rvec": cp[None, :3], "tvec": cp[None, 3:6]}
        return project_points(p, X[None], camera=0)[0] - xy

    f = jax.vmap(jax.jacfwd(one, argnums=(0, 1)))
    jc, jp = f(cams[obs.cam], poses[obs.pose], obs.obj, obs.xy)
    return np.asarray(jax.vmap(one)(cams[obs.cam], poses[obs.pose], obs.obj, obs.xy)), np.asarray(jc), \
        np.asarray(jp)


def test_board_jacobian_matches_finite_differences():
    rng = np.random.default_rng(6)
    cams, poses, b, *_ = _random_problem(rng)
    _, Jc, Jp = board_residuals(cams, poses, b, jac=True)
    for j in range(15):
        d = np.zeros_like(cams)
        d[:, j] = 1e-6 * max(1.0, np.abs(cams[:, j]).max() * 1e-3)
        num = (board_residuals(cams + d, poses, b) - board_residuals(cams - d, poses, b)) / (2 * d[0, j])
        np.testing.assert_allclose(Jc[:, :, j], num, rtol=1e-4, atol=1e-4 * np.abs(num).max() + 1e-7)
    for j in range(6):
        d = np.zeros_like(poses)
        d[:, j] = 1e-6
        num = (board_residuals(cams, poses + d, b) - board_residuals(cams, poses - d, b)) / 2e-6
        np.testing.assert_allclose(Jp[:, :, j], num, rtol=1e-4, atol=1e-4 * np.abs(num).max() + 1e-7)


@pytest.mark.slow  # compiling the JAX reference takes 10-50 s on the shared machine
def test_board_jacobian_matches_jax_autodiff():
    rng = np.random.default_rng(1)
    cams, poses, b, *_ = _random_problem(rng)
    r, Jc, Jp = board_residuals(cams, poses, b, jac=True)
    r_ref, jc_ref, jp_ref = _jax_board(cams, poses, b)
    np.testing.assert_allclose(r, r_ref, atol=1e-8)
    scale = np.abs(jc_ref).max(axis=(0, 1)) + 1e-12
    np.testing.assert_allclose(Jc / scale, jc_ref / scale, atol=1e-9)
    np.testing.assert_allclose(Jp, jp_ref, rtol=1e-8, atol=1e-6)


def test_wand_jacobian_matches_finite_differences_of_exact_model():
    # central differences in float64 on a smooth function: agreement to ~1e-6 relative checks every term
    rng = np.random.default_rng(2)
    cams, _, _, wc, wd, w = _random_problem(rng)
    from mocap.calibrate.bundle import _basis

    e1, e2 = _basis(wd)
    wv = np.column_stack([wc, rng.normal(0, 0.05, (len(wc), 2))])
    r, Jc, Jw = wand_residuals(cams, wv, wd, e1, e2, w, jac=True)
    h = 1e-6
    for j in range(15):
        d = np.zeros_like(cams)
        d[:, j] = h * max(1.0, np.abs(cams[:, j]).max() * 1e-3)
        num = (wand_residuals(cams + d, wv, wd, e1, e2, w) - wand_residuals(cams - d, wv, wd, e1, e2, w)) / (
            2 * d[0, j])
        np.testing.assert_allclose(Jc[:, :, j], num, rtol=1e-4, atol=1e-4 * np.abs(num).max() + 1e-7)
    for j in range(5):
        d = np.zeros_like(wv)
        d[:, j] = h
        num = (wand_residuals(cams, wv + d, wd, e1, e2, w)
               - wand_residuals(cams, wv - d, wd, e1, e2, w)) / (2 * h)
        np.testing.assert_allclose(Jw[:, :, j], num, rtol=1e-4, atol=1e-4 * np.abs(num).max() + 1e-7)


def test_residuals_match_cv2_project_points():
    rng = np.random.default_rng(3)
    cams, poses, b, *_ = _random_problem(rng, C=2, P=2, N=50)
    r = board_residuals(cams, poses, b)
    for n in range(0, 50, 7):
        c, p = b.cam[n], b.pose[n]
        X = rotation_matrix(poses[p, :3]) @ b.obj[n] + poses[p, 3:]
        K = np.array([[cams[c, 6], 0, cams[c, 8]], [0, cams[c, 7], cams[c, 9]], [0, 0, 1]])
        uv, _ = cv2.projectPoints(X[None], cams[c, :3], cams[c, 3:6], K, cams[c, 10:15])
        np.testing.assert_allclose(r[n] + b.xy[n], uv.reshape(2), atol=1e-9)


def _exact_problem(rng, noise=0.0, outliers=0):
    """Cameras on a ring looking at a board moved through the middle; observations projected exactly."""
    from mocap.synth.rig import look_at

    C, P = 4, 12
    ang = np.linspace(0, 2 * np.pi, C, endpoint=False)
    centres = np.column_stack([3 * np.cos(ang), 3 * np.sin(ang), np.full(C, 1.5)])
    rv = look_at(centres, np.zeros((C, 3)) + [0, 0, 1.0])
    R = rotation_matrix(rv)
    tv = -np.einsum("cij,cj->ci", R, centres)
    K = np.tile(np.array([[1000.0, 0, 640], [0, 1001.0, 360], [0, 0, 1]]), (C, 1, 1))
    dist = np.tile([-0.2, 0.05, 1e-4, -2e-4, 0.0], (C, 1))
    cams = cam_vector(K, dist, rv, tv)
    gx, gy = np.meshgrid(np.arange(6) * 0.1, np.arange(4) * 0.1)
    obj = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(24)])
    poses = np.column_stack([rng.normal(0, 0.4, (P, 3)), rng.normal(0, 0.3, (P, 2)),
                             1.0 + rng.normal(0, 0.2, P)])
    cam, pose = np.meshgrid(np.arange(C), np.arange(P), indexing="ij")
    cam = np.repeat(cam.ravel(), 24)
    pose = np.repeat(pose.ravel(), 24)
    o = np.tile(obj, (C * P, 1))
    b = BoardObs(cam, pose, o, np.zeros((len(cam), 2)))
    uv = board_residuals(cams, poses, b)
    xy = uv + rng.normal(0, noise, uv.shape) if noise else uv
    if outliers:
        idx = rng.choice(len(xy), outliers, replace=False)
        xy[idx] += rng.uniform(20, 50, (outliers, 2))
    return cams, poses, BoardObs(cam, pose, o, xy)


@pytest.mark.parametrize("refine", [False, True])
def test_recovers_exact_solution_from_perturbed_start(refine):
    rng = np.random.default_rng(4)
    cams, poses, b = _exact_problem(rng)
    free = np.zeros((4, 15), bool)
    free[1:, :6] = True
    if refine:
        free[:, 6:14] = True  # k3 held: one plane at a time does not separate it well
    start = cams.copy()
    start[1:, :3] += rng.normal(0, 0.01, (3, 3))
    start[1:, 3:6] += rng.normal(0, 0.02, (3, 3))
    if refine:
        start[:, 6:8] *= 1.02
        start[:, 10] *= 0.8
    p0 = poses + rng.normal(0, 0.01, poses.shape)
    none = np.zeros((0, 3))
    out, pf, _, _, info = bundle_adjust(BAProblem(start, free, p0, b, none, none, None))
    assert np.sqrt(np.mean(np.sum(info["board_residuals"] ** 2, axis=1))) < 1e-6
    np.testing.assert_allclose(out, cams, atol=1e-6 * np.maximum(1, np.abs(cams)).max())
    np.testing.assert_allclose(pf, poses, atol=1e-7)


def test_robust_loss_ignores_outliers():
    rng = np.random.default_rng(5)
    cams, poses, b = _exact_problem(rng, noise=0.1, outliers=30)
    free = np.zeros((4, 15), bool)
    free[1:, :6] = True
    start = cams.copy()
    start[1:, 3:6] += 0.01
    res = {}
    for loss in ("huber", "linear"):
        none = np.zeros((0, 3))
        out, *_ = bundle_adjust(BAProblem(start, free, poses.copy(), b, none, none, None),
                                loss=loss, f_scale=1.0)
        res[loss] = np.abs(out[:, 3:6] - cams[:, 3:6]).max()
    assert res["huber"] < 1e-3  # metres
    assert res["huber"] < res["linear"] / 3


def test_noise_sigmas_per_group_robust_and_pooled():
    from mocap.calibrate.bundle import noise_sigmas

    rng = np.random.default_rng(6)
    r = np.concatenate([rng.normal(0, 0.03, (4000, 2)), rng.normal(0, 0.2, (4000, 2)),
                        rng.normal(0, 0.05, (10, 2))])
    r[:200] += 30.0  # outliers: 5 % of group 0, the MAD ignores them
    group = np.repeat([0, 1, 2], [4000, 4000, 10])
    pool = np.repeat([0, 1, 0], [4000, 4000, 10])
    sig, levels = noise_sigmas(r, group, pool)
    assert abs(levels[0] / 0.03 - 1) < 0.1 and abs(levels[1] / 0.2 - 1) < 0.05
    assert abs(levels[2] / levels[0] - 1) < 0.01  # too few of its own (0.05): its pool's level, ~0.03
    np.testing.assert_array_equal(sig, np.array([levels[g] for g in group]))
    sig, levels = noise_sigmas(np.zeros((50, 2)), np.zeros(50, np.int64))
    assert levels[0] == 1e-3  # never zero: the weights stay finite


def test_noise_weights_rescale_cost_not_solution_and_help_with_mixed_noise():
    """Weights by each camera's noise: the same solution for a common scale (linear loss), residuals still
    in px; with one camera 10x noisier, the weighted solution is closer to the truth."""
    rng = np.random.default_rng(8)
    cams, poses, b = _exact_problem(rng)
    uv = b.xy.copy()
    sig_cam = np.array([0.02, 0.02, 0.2, 0.02])
    sig = sig_cam[b.cam]
    errs = {"equal": [], "weighted": []}
    for trial in range(3):
        xy = uv + rng.normal(0, 1, uv.shape) * sig[:, None]
        bb = BoardObs(b.cam, b.pose, b.obj, xy)
        free = np.zeros((4, 15), bool)
        free[1:, :6] = True
        none = np.zeros((0, 3))
        prob = BAProblem(cams.copy(), free, poses.copy(), bb, none, none, None)
        a = bundle_adjust(prob, loss="linear")
        c = bundle_adjust(prob, loss="linear", sigma_board=np.full(len(sig), 0.37))
        if trial == 0:
            np.testing.assert_allclose(c[0], a[0], atol=1e-9)
            np.testing.assert_allclose(c[4]["board_residuals"], a[4]["board_residuals"], atol=1e-9)
        wt = bundle_adjust(prob, loss="huber", f_scale=3.0, sigma_board=sig)
        for key, sol in (("equal", a), ("weighted", wt)):
            errs[key].append(np.abs(sol[0][:, 3:6] - cams[:, 3:6]).max())
    assert np.mean(errs["weighted"]) < 0.6 * np.mean(errs["equal"])
