"""`mocap.solve.ik`: the analytic normal equations against autodiff, convergence, robustness, flags."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.rotations import quat_conj, quat_mul
from mocap.synth.markers import marker_positions
from mocap.synth.motions import make_motion
from mocap.synth.subject import subject_markerset, subject_skeleton


def bone_axes(sk) -> np.ndarray:
    """(J, 3) unit direction of each joint's bone in its own frame (first child or end site; +Z else)."""
    ax = np.tile([0.0, 0.0, 1.0], (sk.n_joints, 1))
    for j in range(sk.n_joints):
        kids = np.flatnonzero(sk.parents == j)
        ends = np.flatnonzero(sk.end_parents == j)
        v = sk.offsets[kids[0]] if kids.size else (sk.end_offsets[ends[0]] if ends.size else None)
        if v is not None and sk.parents[j] >= 0 and np.linalg.norm(v) > 0:
            ax[j] = v / np.linalg.norm(v)
    return ax


def angle_errors(sk, ms, estimate, truth):
    """Swing and axial-twist errors (degrees, (F, J)) of local rotations, and the (J,) joints that are
    observable: some marker on the joint's segment or below it."""
    e = quat_mul(quat_conj(truth), estimate)
    e = e * np.where(e[..., :1] < 0, -1.0, 1.0)
    b = bone_axes(sk)
    twist = np.degrees(2 * np.arctan2(np.sum(e[..., 1:] * b, axis=-1), e[..., 0]))
    total = np.degrees(2 * np.arctan2(np.linalg.norm(e[..., 1:], axis=-1), e[..., 0]))
    swing = np.sqrt(np.maximum(total ** 2 - twist ** 2, 0.0))
    mj = ms.check(sk)
    observed = np.zeros(sk.n_joints, bool)
    for m in mj:
        j = m
        while j >= 0:
            observed[j] = True
            j = sk.parents[j]
    return swing, twist, observed


@pytest.fixture(scope="module")
def problem():
    from mocap.solve.ik import build_model
    from mocap.solve.solver import subject_limits

    sk, ms = subject_skeleton(), subject_markerset()
    model = build_model(sk, ms.check(sk), ms.offsets, ms.weights, subject_limits(sk))
    return sk, ms, model


def _tiny():
    """A 5-joint chain with every kind of parameter: a free root (positions + 3 rotations), a ball, a
    two-channel and a one-channel joint, and a joint without markers."""
    from mocap.skeleton import Skeleton

    ch = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
    sk = Skeleton(("root", "ball", "two", "hinge", "tip"), [-1, 0, 1, 2, 3],
                  [[0, 0, 1], [0.1, 0, 0], [0, 0, 0.3], [0, 0.05, 0.25], [0, 0, 0.1]],
                  (ch, ("Zrotation", "Xrotation", "Yrotation"), ("Yrotation", "Xrotation"), ("Xrotation",),
                   ("Zrotation", "Xrotation", "Yrotation")))
    mj = [0, 0, 0, 1, 1, 2, 2, 3, 3]
    off = [[0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1], [0.05, 0, 0.1], [0, 0.05, 0.2], [0.04, 0, 0.1],
           [0, 0.05, 0.15], [0.03, 0, 0.1], [0, -0.04, 0.05]]
    return sk, mj, off


@pytest.mark.parametrize("priors", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_normal_equations_match_autodiff(priors):
    """H = J^T W J and g = J^T W r against jax.jacfwd (plain least squares), and g against jax.grad of
    the whole cost (robust loss, rest prior, active soft limits, temporal prior)."""
    from mocap._jax import configure_jax
    from mocap.rotations import quat_from_rotvec
    from mocap.solve.ik import IKOptions, JointLimits, _build, build_model, kernel_weights

    jax = configure_jax()
    import jax.numpy as jnp

    sk, mj, off = _tiny()
    rng = np.random.default_rng(0)
    q = jnp.asarray(quat_from_rotvec(rng.normal(0, 0.4, (5, 3))))
    from mocap.solve.solver import _project_to_channels

    q = jnp.asarray(_project_to_channels(sk, np.asarray(q)[None])[0])
    t = jnp.asarray([[0.1, -0.2, 1.0]])
    geom0 = (jnp.asarray(sk.offsets), jnp.asarray(off, dtype=float))
    obs = jnp.asarray(rng.normal(0, 0.3, (len(mj), 3)))
    w = jnp.asarray(rng.uniform(0.5, 2.0, len(mj)))
    if not priors:
        model = build_model(sk, mj, off)
        assert model.n_dofs == 3 + 3 + 3 + 2 + 1  # the marker-less tip has no parameter
        opts = IKOptions(robust_scale=float("inf"), rest_prior=0.0)
        b = _build(model, opts, False)
        geom = geom0 + (jnp.asarray(kernel_weights(opts, smooth=False)),)
        cost, h, g, wq = jax.jit(b["normal_equations"])(q, t, obs, w, q, t, geom)

        def res(d):
            qn, tn = b["update"](q, t, wq, d)
            wq2, wp2 = b["fk"](qn, tn, geom)
            return ((b["markers"](wq2, wp2, geom) - obs) * jnp.sqrt(w)[:, None]).reshape(-1)

        jn = jax.jit(jax.jacfwd(res))(jnp.zeros(model.n_dofs))
        r = jax.jit(res)(jnp.zeros(model.n_dofs))
        assert np.abs(jn.T @ r - g).max() < 1e-12
        assert np.abs(jn.T @ jn - h).max() < 1e-12
        return
    lim = JointLimits(("ZXY", "XYZ", "ZXY", "XYZ", "XYZ"), np.ones((5, 3)), np.full((5, 3), -0.05),
                      np.full((5, 3), 0.05))  # tight: several active
    model = build_model(sk, mj, off, limits=lim)
    opts = IKOptions(robust_scale=0.05, rest_prior=0.3, limit_weight=0.5, smooth_weight=0.5,
                     smooth_translation_weight=0.2)
    b = _build(model, opts, True)
    geom = geom0 + (jnp.asarray(kernel_weights(opts)),)
    qref = jnp.asarray(_project_to_channels(sk, quat_from_rotvec(rng.normal(0, 0.2, (1, 5, 3))))[0])
    tref = t + 0.05
    cost, h, g, wq = jax.jit(b["normal_equations"])(q, t, obs, w, qref, tref, geom)

    def total(d):
        qn, tn = b["update"](q, t, wq, d)
        return b["cost"](qn, tn, obs, w, qref, tref, geom)

    gn = jax.jit(jax.grad(total))(jnp.zeros(model.n_dofs))
    assert np.abs(gn - g).max() < 1e-12 * max(1.0, float(np.abs(g).max())) + 1e-14
    assert np.all(np.linalg.eigvalsh(np.asarray(h)) > 0)


def test_recovers_exact_pose_and_keeps_channel_layout(problem):
    """Noise-free markers from a perturbed start: the exact pose back (micrometres), hinges stay hinges."""
    from mocap.rotations import quat_from_rotvec
    from mocap.solve.ik import solve_frames
    from mocap.solve.solver import _project_to_channels

    sk, ms, model = problem
    mo = make_motion("walk", duration=0.5)
    x = marker_positions(mo, ms)
    rng = np.random.default_rng(1)
    q0 = quat_mul(mo.rotations, quat_from_rotvec(rng.normal(0, 0.1, mo.rotations.shape[:-1] + (3,))))
    q0 = _project_to_channels(sk, q0)
    t0 = mo.positions + rng.normal(0, 0.02, mo.positions.shape)
    res = solve_frames(model, x, q0, t0)
    assert res.converged.all()
    from mocap.kinematics import forward_kinematics

    wp = forward_kinematics(sk, res.rotations, res.positions)[1]
    err = np.linalg.norm(wp - mo.world_positions(), axis=-1)
    assert err.max() < 5e-4, err.max()  # the rest prior's pull on poses is well under a millimetre
    assert err.mean() < 5e-5, err.mean()
    knee = sk.index("RightLeg")
    assert np.abs(res.rotations[:, knee, 2:]).max() < 1e-12  # only X rotation (the file's X)
    elbow = sk.index("LeftForeArm")
    from mocap.io.bvh import format_bvh, parse_bvh
    from mocap.motion import Motion

    back = parse_bvh(format_bvh(Motion(sk, res.rotations, res.positions, mo.frame_time)))
    from mocap.rotations import quat_angle

    assert np.degrees(quat_angle(back.rotations[:, elbow], res.rotations[:, elbow])).max() < 1e-4
    assert res.compile_s >= 0 and res.solve_s > 0


def test_robust_loss_ignores_a_jumping_marker(problem):
    from mocap.solve.ik import solve_frames

    sk, ms, model = problem
    mo = make_motion("walk", duration=0.5)
    x = marker_positions(mo, ms).copy()
    x[:, ms.index("LELB")] += np.array([0.08, -0.05, 0.06])  # a swapped / jumping marker, 11 cm off
    res = solve_frames(model, x, mo.rotations, mo.positions)
    from mocap.kinematics import forward_kinematics

    wp = forward_kinematics(sk, res.rotations, res.positions)[1]
    err = np.linalg.norm(wp - mo.world_positions(), axis=-1)
    assert err.mean() < 3e-3, err.mean()


def test_frames_that_do_not_converge_are_kept_and_flagged(problem):
    from mocap.rotations import quat_identity
    from mocap.solve.ik import IKOptions, solve_frames

    sk, ms, model = problem
    mo = make_motion("walk", duration=0.5)
    x = marker_positions(mo, ms)
    q0 = quat_identity(mo.rotations.shape[:-1])
    res = solve_frames(model, x, q0, mo.positions, IKOptions(max_iterations=2, first_iterations=2))
    assert not res.converged.all()
    assert res.rotations.shape == mo.rotations.shape and np.isfinite(res.rotations).all()
    assert (res.iterations <= 2).all()


def test_no_parameters_and_no_frames():
    from mocap.skeleton import Skeleton
    from mocap.solve.ik import build_model, solve_frames

    sk = Skeleton(("a", "b"), [-1, 0], [[0, 0, 0], [0, 0, 1]], (("Zrotation",), ()))
    model = build_model(sk, [0], [[0.1, 0, 0]])
    empty = solve_frames(model, np.zeros((0, 1, 3)), np.zeros((0, 2, 4)), np.zeros((0, 0, 3)))
    assert empty.rotations.shape == (0, 2, 4)


def test_settings_do_not_recompile(problem):
    """Every setting is a runtime argument: a solver compiled once serves any robust scale, priors,
    limit weight, tolerances and temporal weights (only the model's topology and the chunk shape key it)."""
    from mocap.solve.ik import IKOptions, _compiled, solve_frames

    sk, ms, model = problem
    mo = make_motion("walk", duration=0.2)
    x = marker_positions(mo, ms)
    base = solve_frames(model, x, mo.rotations, mo.positions, IKOptions())
    misses = _compiled.cache_info().misses
    other = IKOptions(robust_scale=float("inf"), rest_prior=1e-2, limit_weight=0.5, move_tol=1e-6,
                      x_tol=1e-9, smooth_weight=0.1, smooth_translation_weight=0.1, initial_lambda=1e-3,
                      first_iterations=4, more_iterations=1, max_iterations=9)
    res = solve_frames(model, x, mo.rotations, mo.positions, other, reference=(mo.rotations, mo.positions))
    assert _compiled.cache_info().misses == misses and res.compile_s == 0.0
    assert base.converged.all() and res.converged.all()
