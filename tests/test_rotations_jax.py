"""mocap.rotations on jax arrays: jit / vmap agree with numpy, and gradients are finite and correct."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

jax = pytest.importorskip("jax")
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

import mocap.rotations as R  # noqa: E402
from mocap.rotations._backend import namespace  # noqa: E402

SEQS_LOWER = ["".join(p) for p in itertools.product("xyz", repeat=3) if p[0] != p[1] and p[1] != p[2]]
ALL_SEQS = SEQS_LOWER + [s.upper() for s in SEQS_LOWER]
TOL = 1e-12
RNG = np.random.default_rng(1234)


def unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


Q = unit(RNG.normal(size=(16, 4)))
Q2 = unit(RNG.normal(size=(16, 4)))
V = RNG.normal(size=(16, 3))
RV = RNG.normal(size=(16, 3)) * np.array([[1.0]] * 12 + [[1e-4], [1e-9], [0.0], [3.0]])
ANG = RNG.uniform(-3, 3, size=(16, 3))
T = RNG.uniform(0, 1, size=16)
M = R.quat_to_matrix(Q)


def close(a, b, tol=TOL):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=tol, rtol=0)


# ---------------------------------------------------------------- namespace dispatch


def test_namespace_dispatch():
    assert namespace(np.zeros(3)) is np
    assert namespace(np.zeros(3), jnp.zeros(3)) is jnp
    assert namespace(1.0, [1, 2]) is np
    seen = []

    @jax.jit
    def f(x):
        seen.append(namespace(x))
        return R.quat_mul(x, x)

    out = f(jnp.asarray(Q))
    assert seen == [jnp]
    assert isinstance(out, jax.Array)
    assert isinstance(R.quat_mul(jnp.asarray(Q), Q2), jax.Array)  # mixed inputs -> jax
    assert R.quat_to_matrix(jnp.asarray(Q)).dtype == jnp.float64


# ---------------------------------------------------------------- jit agrees with numpy

CASES = {
    "quat_mul": (R.quat_mul, (Q, Q2)),
    "quat_conj": (R.quat_conj, (Q,)),
    "quat_inv": (R.quat_inv, (Q * 2.0,)),
    "quat_normalize": (R.quat_normalize, (Q * 3.0,)),
    "quat_apply": (R.quat_apply, (Q, V)),
    "quat_to_matrix": (R.quat_to_matrix, (Q,)),
    "quat_from_matrix": (R.quat_from_matrix, (M,)),
    "quat_from_xyzw": (R.quat_from_xyzw, (Q,)),
    "quat_to_xyzw": (R.quat_to_xyzw, (Q,)),
    "quat_canonical": (R.quat_canonical, (Q,)),
    "quat_angle": (R.quat_angle, (Q,)),
    "quat_angle2": (R.quat_angle, (Q, Q2)),
    "quat_from_axis_angle": (R.quat_from_axis_angle, (V, T * 6)),
    "quat_from_rotvec": (R.quat_from_rotvec, (RV,)),
    "quat_to_rotvec": (R.quat_to_rotvec, (R.quat_from_rotvec(RV),)),
    "quat_to_axis_angle": (R.quat_to_axis_angle, (R.quat_from_rotvec(RV),)),
    "quat_slerp": (R.quat_slerp, (Q, Q2, T)),
    "quat_continuous": (R.quat_continuous, (Q,)),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_jit_matches_numpy(name):
    fn, args = CASES[name]
    want = fn(*args)
    got = jax.jit(fn)(*[jnp.asarray(a) for a in args])
    if isinstance(want, tuple):
        for g, w in zip(got, want, strict=True):
            close(g, w)
    else:
        assert isinstance(got, jax.Array)
        close(got, want)


def test_matrix_180_under_jit():
    rv = np.array([[np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi], [np.pi / np.sqrt(2), np.pi / np.sqrt(2), 0]])
    m = R.quat_to_matrix(R.quat_from_rotvec(rv))
    close(jax.jit(R.quat_from_matrix)(jnp.asarray(m)), R.quat_from_matrix(m))


@pytest.mark.parametrize("seq", ALL_SEQS)
def test_euler_jit_matches_numpy(seq):
    # one compiled round trip per sequence; gimbal lock (handled with where) included in the batch
    mid = 0.0 if seq[0].lower() == seq[2].lower() else np.pi / 2
    ang = np.concatenate([ANG, [[0.4, mid, -0.9], [1.0, -mid, 0.3]]])
    q = np.concatenate([Q, R.quat_from_euler(ang[-2:], seq)])

    @jax.jit
    def f(q, a):
        return R.quat_to_euler(q, seq), R.quat_from_euler(a, seq, degrees=True)

    e, qq = f(jnp.asarray(q), jnp.asarray(np.degrees(ang)))
    assert np.all(np.isfinite(np.asarray(e)))
    close(e, R.quat_to_euler(q, seq))
    close(qq, R.quat_from_euler(ang, seq))


@pytest.mark.parametrize("seq", ["ZXY", "xyz", "ZXZ"])
def test_continuity_jit_matches_numpy(seq):
    deg = np.arange(0.0, 725.0, 5.0)
    # (F, 3, 4): spins about x, y and z side by side
    q = np.stack([R.quat_from_axis_angle(np.eye(3)[k], np.radians(deg)) for k in range(3)], axis=1)
    f = jax.jit(lambda q: R.quat_to_euler_continuous(q, seq, axis=0, degrees=True))
    want = R.quat_to_euler_continuous(q, seq, degrees=True)
    close(f(jnp.asarray(q)), want, 1e-9)
    g = jax.jit(lambda a: R.euler_continuous(a, seq, axis=1))
    e = np.swapaxes(R.quat_to_euler(q, seq), 0, 1)
    close(g(jnp.asarray(e)), R.euler_continuous(e, seq, axis=1), 1e-9)


# ---------------------------------------------------------------- vmap agrees with numpy batching


def test_vmap_matches_numpy():
    jq, jq2, jv, jt = (jnp.asarray(a) for a in (Q, Q2, V, T))

    def vm(fn, **kw):
        return jax.jit(jax.vmap(fn, **kw))

    close(vm(R.quat_mul)(jq, jq2), R.quat_mul(Q, Q2))
    close(vm(R.quat_apply)(jq, jv), R.quat_apply(Q, V))
    close(vm(R.quat_to_matrix)(jq), R.quat_to_matrix(Q))
    close(vm(R.quat_from_matrix)(jnp.asarray(M)), R.quat_from_matrix(M))
    close(vm(R.quat_from_rotvec)(jnp.asarray(RV)), R.quat_from_rotvec(RV))
    close(vm(R.quat_to_rotvec)(jq), R.quat_to_rotvec(Q))
    close(vm(R.quat_slerp)(jq, jq2, jt), R.quat_slerp(Q, Q2, T))
    close(vm(R.quat_slerp, in_axes=(None, None, 0))(jq[0], jq2[0], jt), R.quat_slerp(Q[0], Q2[0], T))
    close(vm(lambda q: R.quat_to_euler(q, "ZXY"))(jq), R.quat_to_euler(Q, "ZXY"))
    close(vm(lambda a: R.quat_from_euler(a, "zxz"))(jnp.asarray(ANG)), R.quat_from_euler(ANG, "zxz"))
    # frames in each vmapped slice: (F, J, 4) mapped over joints
    rv = np.cumsum(RNG.normal(scale=0.3, size=(50, 5, 3)), axis=0)
    q = R.quat_from_rotvec(rv)
    f = jax.jit(jax.vmap(lambda x: R.quat_to_euler_continuous(x, "ZXY"), in_axes=1, out_axes=1))
    close(f(jnp.asarray(q)), R.quat_to_euler_continuous(q, "ZXY"), 1e-9)
    close(vm(R.quat_continuous, in_axes=1, out_axes=1)(jnp.asarray(q)), R.quat_continuous(q))


# ---------------------------------------------------------------- gradients


W3 = RNG.normal(size=3)
W4 = RNG.normal(size=4)
W9 = RNG.normal(size=(3, 3))
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
GENERIC_Q = unit(np.array([0.6, -0.3, 0.5, 0.4]))
OTHER_Q = unit(np.array([0.2, 0.9, -0.1, 0.3]))

# Scalar losses of one flat parameter vector. Each is compiled once (grad and a vmapped evaluation for
# the finite differences) and reused for every evaluation point, which keeps this module fast.


def loss_to_rotvec(x):
    return jnp.sum(R.quat_to_rotvec(x) * W3)


def loss_from_rotvec(x):
    return jnp.sum(R.quat_from_rotvec(x) * W4)


def loss_slerp(x):  # x = (q0, q1, t)
    return jnp.sum(R.quat_slerp(x[:4], x[4:8], x[8]) * W4)


def loss_to_matrix(x):
    return jnp.sum(R.quat_to_matrix(x) * W9)


def loss_misc(x):  # several functions at once, x a quaternion
    return (
        jnp.sum(R.quat_apply(x, W3) * W3)
        + jnp.sum(R.quat_normalize(1.7 * x) * W4)
        + jnp.sum(R.quat_from_matrix(R.quat_to_matrix(x)) * W4)
        + jnp.sum(R.quat_mul(x, GENERIC_Q) * W4)
        + R.quat_angle(x, OTHER_Q)
        + jnp.sum(R.quat_from_axis_angle(x[1:] + 0.3, 2.0 * x[0]) * W4)
        + jnp.sum(R.quat_to_euler(R.quat_normalize(x + GENERIC_Q), "ZXY") * W3)
    )


def _loss_euler(seq):
    def loss(x):
        return jnp.sum(R.quat_from_euler(x, seq) * W4) + jnp.sum(R.euler_to_matrix(x, seq) * W9)

    return loss


LOSS_EULER = {seq: _loss_euler(seq) for seq in ["ZXY", "xyz", "ZXZ", "yzy"]}
_COMPILED = {}


def check_grad(f, x, h=1e-6, rtol=1e-6, atol=1e-7):
    """jax.grad of the scalar f at x (a numpy vector) is finite and matches central differences."""
    if f not in _COMPILED:
        _COMPILED[f] = (jax.jit(jax.grad(f)), jax.jit(jax.vmap(f)))
    grad, batched = _COMPILED[f]
    x = np.asarray(x, dtype=float)
    g = np.asarray(grad(jnp.asarray(x)))
    assert np.all(np.isfinite(g)), g
    eye = np.eye(x.size) * h
    vals = np.asarray(batched(jnp.asarray(np.concatenate([x + eye, x - eye]))))
    num = (vals[: x.size] - vals[x.size :]) / (2 * h)
    np.testing.assert_allclose(g, num, rtol=rtol, atol=atol)
    return g


@pytest.mark.parametrize("q", [IDENTITY, GENERIC_Q, unit(np.array([1.0, 1e-5, -2e-5, 1e-5])), -GENERIC_Q])
def test_grad_quat_to_rotvec(q):
    g = check_grad(loss_to_rotvec, q)
    if q is IDENTITY:  # log(1 + v) ~ 2 v
        np.testing.assert_allclose(g, np.concatenate([[0.0], 2 * W3]), atol=1e-14)


# zero, generic, and either side of the 1e-3 rad switch between series and closed form
ROTVECS = [
    np.zeros(3),
    np.array([0.3, -1.1, 0.8]),
    np.array([1e-4, 3e-4, -2e-4]),
    np.array([6e-4, -7e-4, 5e-4]),
    np.array([5e-4, -6e-4, 4e-4]),
]
_JAC_FROM_ROTVEC = jax.jit(jax.jacfwd(R.quat_from_rotvec))


@pytest.mark.parametrize("r", ROTVECS)
def test_grad_quat_from_rotvec(r):
    check_grad(loss_from_rotvec, r)
    g = np.asarray(_JAC_FROM_ROTVEC(jnp.asarray(r)))
    assert np.all(np.isfinite(g))
    if not np.any(r):  # exp(r) ~ (1, r / 2)
        np.testing.assert_allclose(g, np.vstack([np.zeros(3), 0.5 * np.eye(3)]), atol=1e-15)


SLERP_CASES = {
    "identity": (IDENTITY, IDENTITY, 0.3),
    "generic": (GENERIC_Q, OTHER_Q, 0.7),
    "tiny": (GENERIC_Q, R.quat_mul(GENERIC_Q, R.quat_from_rotvec([1e-9, 0, 0])), 0.5),
    "opposite": (GENERIC_Q, -OTHER_Q, 0.4),
    "t=0": (GENERIC_Q, OTHER_Q, 0.0),
}


@pytest.mark.parametrize("case", sorted(SLERP_CASES))
def test_grad_quat_slerp(case):
    q0, q1, t = SLERP_CASES[case]
    check_grad(loss_slerp, np.concatenate([q0, q1, [t]]))


@pytest.mark.parametrize("q", [IDENTITY, GENERIC_Q, GENERIC_Q * 2.5])
def test_grad_quat_to_matrix(q):
    check_grad(loss_to_matrix, q)


@pytest.mark.parametrize("seq", sorted(LOSS_EULER))
@pytest.mark.parametrize("angles", [np.zeros(3), np.array([0.4, -1.2, 2.5])])
def test_grad_quat_from_euler(seq, angles):
    check_grad(LOSS_EULER[seq], angles)


@pytest.mark.parametrize("q", [IDENTITY, GENERIC_Q])
def test_grad_other_functions(q):
    check_grad(loss_misc, q)


def test_gradient_descent_recovers_rotation():
    """A small end-to-end use: fit a rotation vector so quat_apply maps points onto targets."""
    pts = RNG.normal(size=(20, 3))
    true = np.array([0.4, -0.8, 1.3])
    target = R.quat_apply(R.quat_from_rotvec(true), pts)

    def loss(r):
        return jnp.sum((R.quat_apply(R.quat_from_rotvec(r), pts) - target) ** 2)

    step = jax.jit(lambda r: r - 0.01 * jax.grad(loss)(r))
    r = jnp.zeros(3)  # start at the identity: the gradient there must be finite and useful
    for _ in range(500):
        r = step(r)
    close(r, true, 1e-6)
