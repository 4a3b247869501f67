"""Forward kinematics against an independent per-joint loop with scipy, in numpy and in JAX."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap.kinematics import end_site_positions, forward_kinematics
from mocap.skeleton import Skeleton


def _random_skeleton(rng, n_joints=25, position_every=4):
    parents = [-1] + [int(rng.integers(0, j)) for j in range(1, n_joints)]
    channels = []
    for j in range(n_joints):
        pos = ("Xposition", "Yposition", "Zposition") if j % position_every == 0 else ()
        channels.append(pos + ("Zrotation", "Xrotation", "Yrotation"))
    ends = [j for j in range(n_joints) if j not in parents]
    return Skeleton(tuple(f"j{j}" for j in range(n_joints)), parents, rng.normal(size=(n_joints, 3)),
                    tuple(channels), ends, rng.normal(size=(len(ends), 3)))


def _reference(sk, rot_xyzw, local_pos):
    """Per-joint loop (vectorised over frames only) with scipy's Rotation."""
    F, J = rot_xyzw.shape[:2]
    wr = [None] * J
    wp = np.zeros((F, J, 3))
    for j in range(J):
        r = Rotation.from_quat(rot_xyzw[:, j])
        p = sk.parents[j]
        if p < 0:
            wr[j], wp[:, j] = r, local_pos[:, j]
        else:
            wr[j] = wr[p] * r
            wp[:, j] = wp[:, p] + wr[p].apply(local_pos[:, j])
    return wr, wp


@pytest.fixture(scope="module")
def case():
    rng = np.random.default_rng(7)
    sk = _random_skeleton(rng)
    F = 40
    xyzw = Rotation.random(F * sk.n_joints, random_state=3).as_quat().reshape(F, sk.n_joints, 4)
    rot = xyzw[..., [3, 0, 1, 2]]
    pos = rng.normal(size=(F, len(sk.position_joints), 3))
    local = np.broadcast_to(sk.offsets, (F, sk.n_joints, 3)).copy()
    local[:, sk.position_joints] = pos
    return sk, rot, pos, xyzw, local


def test_fk_matches_scipy_loop(case):
    sk, rot, pos, xyzw, local = case
    wq, wp = forward_kinematics(sk, rot, pos)
    ref_r, ref_p = _reference(sk, xyzw, local)
    np.testing.assert_allclose(wp, ref_p, atol=1e-12)
    for j in range(sk.n_joints):
        got = Rotation.from_quat(wq[:, j][:, [1, 2, 3, 0]])
        assert np.all((ref_r[j].inv() * got).magnitude() < 1e-12)
    ends = end_site_positions(sk, wq, wp)
    for e, j in enumerate(sk.end_parents):
        expected = ref_p[:, j] + ref_r[j].apply(np.array(sk.end_offsets[e]))
        np.testing.assert_allclose(ends[:, e], expected, atol=1e-12)


def test_fk_batch_shapes(case):
    sk, rot, pos, *_ = case
    wq, wp = forward_kinematics(sk, rot.reshape(4, 10, sk.n_joints, 4), pos.reshape(4, 10, -1, 3))
    wq1, wp1 = forward_kinematics(sk, rot, pos)
    np.testing.assert_allclose(wp.reshape(40, -1, 3), wp1, atol=0)
    single_q, single_p = forward_kinematics(sk, rot[3], pos[3])
    np.testing.assert_allclose(single_p, wp1[3], atol=1e-14)


def test_fk_several_roots_and_no_position_joints():
    sk = Skeleton(("a", "b", "c"), [-1, -1, 1], [[1, 0, 0], [0, 2, 0], [0, 0, 3]],
                  (("Xrotation",), ("Yrotation",), ()))
    q = np.tile([1.0, 0, 0, 0], (2, 3, 1))
    wq, wp = forward_kinematics(sk, q, np.zeros((2, 0, 3)))
    np.testing.assert_allclose(wp[0], [[1, 0, 0], [0, 2, 0], [0, 2, 3]])


jax = pytest.importorskip("jax")


def test_fk_in_jax_jit_and_grad(case):
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    sk, rot, pos, *_ = case
    fk = jax.jit(lambda r, p: forward_kinematics(sk, r, p))
    wq, wp = fk(jnp.asarray(rot), jnp.asarray(pos))
    wq_np, wp_np = forward_kinematics(sk, rot, pos)
    np.testing.assert_allclose(np.asarray(wp), wp_np, atol=1e-12)
    np.testing.assert_allclose(np.asarray(wq), wq_np, atol=1e-12)

    def loss(r, p):
        return jnp.sum(forward_kinematics(sk, r, p)[1] ** 2)

    gr, gp = jax.jit(jax.grad(loss, argnums=(0, 1)))(jnp.asarray(rot), jnp.asarray(pos))
    assert np.all(np.isfinite(np.asarray(gr))) and np.all(np.isfinite(np.asarray(gp)))
    # Directional derivative against central differences.
    rng = np.random.default_rng(0)
    dr, dp = rng.normal(size=rot.shape), rng.normal(size=pos.shape)
    h = 1e-6
    fd = (loss(rot + h * dr, pos + h * dp) - loss(rot - h * dr, pos - h * dp)) / (2 * h)
    an = np.sum(np.asarray(gr) * dr) + np.sum(np.asarray(gp) * dp)
    assert abs(float(fd) - float(an)) < 1e-5 * max(1.0, abs(float(an)))
    # vmap over a batch of poses gives the same as the batched call.
    wq_v, wp_v = jax.vmap(lambda r, p: forward_kinematics(sk, r, p))(jnp.asarray(rot), jnp.asarray(pos))
    np.testing.assert_allclose(np.asarray(wp_v), wp_np, atol=1e-12)


def test_jax_forward_kinematics_pads_to_buckets(case):
    from mocap.kinematics import _jitted_fk, jax_forward_kinematics

    sk, rot, pos, *_ = case
    for n in (40, 33, 1):
        wq, wp = jax_forward_kinematics(sk, rot[:n], pos[:n])
        wq_np, wp_np = forward_kinematics(sk, rot[:n], pos[:n])
        assert wp.shape == (n, sk.n_joints, 3)
        np.testing.assert_allclose(wp, wp_np, atol=1e-12)
        np.testing.assert_allclose(wq, wq_np, atol=1e-12)
    assert _jitted_fk(sk)._cache_size() == 1  # 40, 33 and 1 frames share the 64-frame bucket
